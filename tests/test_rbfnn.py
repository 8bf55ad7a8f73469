"""RBF network of paper §2.2 (eqs. 4-7) and its parameter vector / checkpoints (SPEC §3-§4, §7)."""

from __future__ import annotations

import math

import pytest
import torch

from arnac_torch import RBFNN, CheckpointError, load_rbf
from arnac_torch.controllers.rbfnn import WIDTH_FLOOR

D64 = torch.float64


def inputs(shape, seed, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return scale * (2 * torch.rand(shape, generator=g, dtype=D64) - 1)


def random_net(seed, **kwargs):
    return RBFNN.random(generator=torch.Generator().manual_seed(seed), **kwargs)


# -- shapes ---------------------------------------------------------------------------------------
def test_parameter_and_output_shapes_without_population():
    net = RBFNN()
    assert (net.inputs, net.hidden, net.outputs, net.population) == (10, 10, 2, None)
    assert net.centres.shape == (10, 10)
    assert net.widths.shape == (10,)
    assert net.weights.shape == (10, 2)
    net = random_net(0)
    assert net(inputs((10,), 1)).shape == (2,)
    assert net(inputs((5, 10), 1)).shape == (5, 2)
    assert net.features(inputs((5, 10), 1)).shape == (5, 10)
    assert net(inputs((3, 4, 10), 1)).shape == (3, 4, 2)
    small = RBFNN(3, 7, 4)
    assert small(inputs((6, 3), 2)).shape == (6, 4)
    assert small.features(inputs((6, 3), 2)).shape == (6, 7)


def test_parameter_and_output_shapes_with_population():
    net = random_net(3, population=4)
    assert net.population == 4
    assert net.centres.shape == (4, 10, 10)
    assert net.widths.shape == (4, 10)
    assert net.weights.shape == (4, 10, 2)
    assert net(inputs((4, 10), 4)).shape == (4, 2)
    assert net(inputs((4, 7, 10), 4)).shape == (4, 7, 2)
    assert net.features(inputs((4, 7, 10), 4)).shape == (4, 7, 10)


def test_wrong_input_width_raises():
    with pytest.raises(ValueError, match="inputs"):
        RBFNN()(inputs((3, 9), 0))


# -- eq. 4 and eqs. 5-6 ---------------------------------------------------------------------------
def test_features_and_output_hand_computed():
    net = RBFNN(2, 2, 1)
    with torch.no_grad():
        net.centres.copy_(torch.tensor([[0.0, 0.0], [1.0, 2.0]]))
        net.widths.copy_(torch.tensor([1.0, 0.5]))
        net.weights.copy_(torch.tensor([[2.0], [3.0]]))
    x = torch.tensor([1.0, 1.0])
    # φ1 = exp(-(1² + 1²) / (2·1²)) = e^-1;  φ2 = exp(-(0² + 1²) / (2·0.5²)) = e^-2
    phi = net.features(x)
    torch.testing.assert_close(phi, torch.tensor([math.exp(-1), math.exp(-2)]))
    torch.testing.assert_close(net(x), torch.tensor([2 * math.exp(-1) + 3 * math.exp(-2)]))


def test_forward_is_weights_transposed_times_features():
    net = random_net(5)
    x = inputs((12, 10), 6, scale=2.0)
    phi = net.features(x)
    assert bool(((phi > 0) & (phi <= 1)).all())
    torch.testing.assert_close(net(x), phi @ net.weights, rtol=1e-14, atol=1e-14)
    # eq. 4 written out per neuron
    for j in range(net.hidden):
        d2 = (x - net.centres[j]).square().sum(-1)
        expected = torch.exp(-d2 / (2 * net.widths[j] ** 2))
        torch.testing.assert_close(phi[:, j], expected, rtol=1e-14, atol=0)


def test_zero_width_is_finite_and_uses_the_floor():
    net = RBFNN(2, 3, 1, dtype=D64)
    with torch.no_grad():
        net.centres.copy_(torch.tensor([[0.0, 0.0], [1e-3, 0.0], [0.5, 0.5]], dtype=D64))
        net.widths.zero_()
        net.weights.fill_(1.0)
    x = torch.tensor([[0.0, 0.0], [1e-3, 0.0], [0.3, -0.2]], dtype=D64)
    phi = net.features(x)
    out = net(x)
    assert bool(torch.isfinite(phi).all()) and bool(torch.isfinite(out).all())
    d2 = (x[:, None, :] - net.centres).square().sum(-1)
    expected = torch.exp(-d2 / (2 * WIDTH_FLOOR**2))
    torch.testing.assert_close(phi, expected, rtol=1e-14, atol=0)
    assert phi[0, 0] == 1.0 and phi[1, 1] == 1.0  # at its own centre
    assert 0 < phi[0, 1] < 1  # distance 1e-3 = one floor width: exp(-1/2)
    torch.testing.assert_close(phi[0, 1], torch.tensor(math.exp(-0.5), dtype=D64))
    # A width below the floor acts as the floor.
    with torch.no_grad():
        net.widths.fill_(-1e-5)
    torch.testing.assert_close(net.features(x), expected, rtol=1e-14, atol=0)


def test_negative_width_gives_same_features():
    net = random_net(7)
    x = inputs((8, 10), 8)
    phi = net.features(x)
    flipped = RBFNN.from_vector(net.to_vector())
    with torch.no_grad():
        flipped.widths.neg_()
    assert bool((flipped.widths != net.widths).any())
    assert torch.equal(flipped.features(x), phi)
    assert torch.equal(flipped(x), net(x))


# -- parameter vector [b, vec(Z), vec(W)] -------------------------------------------------------
def test_vector_size_and_bounds_layout():
    assert RBFNN.vector_size(10, 10, 2) == 130
    lower, upper = RBFNN.bounds()
    assert lower.shape == upper.shape == (130,)
    assert bool((lower[:10] == -10).all()) and bool((upper[:10] == 10).all())
    assert bool((lower[10:110] == -1).all()) and bool((upper[10:110] == 1).all())
    assert bool((lower[110:] == -5).all()) and bool((upper[110:] == 5).all())


def test_to_vector_layout_and_from_vector_round_trip():
    net = random_net(9)
    vec = net.to_vector()
    assert vec.shape == (130,)
    # [b (r), vec(Z) (r·p, row j = centre z_j), vec(W) (r·n, row j = weights of neuron j)]
    assert torch.equal(vec[:10], net.widths)
    assert torch.equal(vec[10:110], net.centres.reshape(-1))
    assert torch.equal(vec[10:20], net.centres[0])
    assert torch.equal(vec[110:], net.weights.reshape(-1))
    assert torch.equal(vec[110:112], net.weights[0])
    back = RBFNN.from_vector(vec)
    assert torch.equal(back.to_vector(), vec)
    for name in ("widths", "centres", "weights"):
        assert torch.equal(getattr(back, name), getattr(net, name))
    # population: [B, D]
    pop = random_net(10, population=3)
    pvec = pop.to_vector()
    assert pvec.shape == (3, 130)
    assert torch.equal(RBFNN.from_vector(pvec).to_vector(), pvec)
    assert RBFNN.from_vector(pvec).population == 3
    assert torch.equal(pvec[1], RBFNN.from_vector(pvec[1]).to_vector())


def test_from_vector_copies_and_detaches():
    vec = random_net(11).to_vector().detach().clone().requires_grad_(True)
    net = RBFNN.from_vector(vec)
    with torch.no_grad():
        net.widths.add_(1.0)
    assert not torch.equal(net.to_vector()[:10], vec[:10])  # no aliasing
    assert net.widths.requires_grad and net.widths.grad_fn is None  # leaf parameter


def test_vector_errors():
    with pytest.raises(ValueError, match="130"):
        RBFNN.from_vector(torch.zeros(129, dtype=D64))
    with pytest.raises(ValueError, match="shape"):
        RBFNN.from_vector(torch.zeros(2, 2, 130, dtype=D64))


def test_small_network_vector_size():
    net = RBFNN.random(3, 4, 2, generator=torch.Generator().manual_seed(0))
    assert net.to_vector().shape == (RBFNN.vector_size(3, 4, 2),) == (24,)


# -- population -----------------------------------------------------------------------------------
def test_population_forward_equals_per_network_loop():
    pop = random_net(12, population=5)
    x = inputs((5, 6, 10), 13, scale=1.5)
    out = pop(x)
    phi = pop.features(x)
    for i in range(5):
        single = RBFNN.from_vector(pop.to_vector()[i])
        torch.testing.assert_close(out[i], single(x[i]), rtol=1e-14, atol=1e-14)
        torch.testing.assert_close(phi[i], single.features(x[i]), rtol=1e-14, atol=1e-14)
    # one sample per network
    x1 = x[:, 0]
    out1 = pop(x1)
    for i in range(5):
        single = RBFNN.from_vector(pop.to_vector()[i])
        torch.testing.assert_close(out1[i], single(x1[i]), rtol=1e-14, atol=1e-14)


# -- module plumbing ------------------------------------------------------------------------------
def test_to_float32_and_state_dict_keys():
    net = random_net(14)
    assert set(net.state_dict()) == {"centres", "widths", "weights"}
    assert {name for name, _ in net.named_parameters()} == {"centres", "widths", "weights"}
    x = inputs((4, 10), 15)
    y64 = net(x)
    net32 = net.to(torch.float32)
    assert all(p.dtype == torch.float32 for p in net32.parameters())
    y32 = net32(x.float())
    assert y32.dtype == torch.float32
    # |y| ≤ Σ|w| ≤ 50; float32 rounding of φ (~1e-7 relative) times Σ|w|: 1e-5 absolute.
    torch.testing.assert_close(y32.double(), y64, rtol=0, atol=1e-5)


def test_random_reproducible_and_within_bounds():
    a = random_net(16).to_vector()
    b = random_net(16).to_vector()
    c = random_net(17).to_vector()
    assert a.dtype == D64
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    pop = random_net(18, population=200).to_vector()
    assert torch.equal(pop, random_net(18, population=200).to_vector())
    lower, upper = RBFNN.bounds()
    assert bool(((pop >= lower) & (pop <= upper)).all())
    # the draw covers each range (uniform): 200 draws per coordinate reach the outer tenths
    for sl, half in ((slice(0, 10), 10.0), (slice(10, 110), 1.0), (slice(110, 130), 5.0)):
        part = pop[:, sl]
        assert part.max() > 0.9 * half and part.min() < -0.9 * half
        assert abs(part.mean().item()) < 0.1 * half
    assert random_net(19, dtype=torch.float32).to_vector().dtype == torch.float32


def test_invalid_constructor_arguments_raise():
    for kwargs, name in (
        ({"inputs": 0}, "inputs"),
        ({"hidden": -1}, "hidden"),
        ({"outputs": 1.5}, "outputs"),
        ({"population": 0}, "population"),
        ({"population": 2.0}, "population"),
        ({"width_floor": 0.0}, "width_floor"),
        ({"width_floor": -1e-3}, "width_floor"),
    ):
        with pytest.raises(ValueError, match=name):
            RBFNN(**kwargs)


# -- checkpoints ----------------------------------------------------------------------------------
def test_save_load_round_trip_identical_outputs(tmp_path):
    x = inputs((7, 10), 20, scale=2.0)
    for net in (random_net(21), random_net(22, population=3)):
        path = tmp_path / f"net{net.population}.pt"
        net.save(path, metadata={"seed": 21, "method": "test"})
        loaded = load_rbf(path)
        assert isinstance(loaded, RBFNN)
        assert loaded.population == net.population
        assert loaded.width_floor == net.width_floor
        xi = x if net.population is None else x[:3]
        assert torch.equal(loaded(xi), net(xi))
        for key, value in net.state_dict().items():
            assert torch.equal(loaded.state_dict()[key], value)
            assert loaded.state_dict()[key].dtype == value.dtype
        assert torch.equal(load_rbf(path).to_vector(), net.to_vector())


def test_save_load_keeps_float32_and_width_floor(tmp_path):
    net = RBFNN(10, 4, 2, width_floor=0.25, dtype=torch.float32)
    path = tmp_path / "f32.pt"
    net.save(path)
    loaded = load_rbf(path)
    assert loaded.weights.dtype == torch.float32
    assert loaded.width_floor == 0.25
    assert loaded.hidden == 4


def test_load_missing_or_foreign_file_raises_checkpoint_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such"):
        load_rbf(tmp_path / "missing.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not an arnac_torch"):
        load_rbf(foreign)
    assert issubclass(CheckpointError, ValueError)
