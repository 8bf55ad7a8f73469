"""The benchmark's independent per-molecule NumPy loop agrees with the batched torch loop."""

from arnac_torch.bench import check_numpy


def test_numpy_reference_loop_matches_the_batched_eager_loop():
    # Two molecules, 0.2 s (200 steps of eq. 20/22 with RK4): the two loops share no code.
    devs = check_numpy(n=2, T=0.2, paths=("eager",))
    assert set(devs) == {"eager"}
    assert devs["eager"] < 1e-9
