"""The benchmark: its independent per-molecule NumPy loop agrees with the batched torch loop,
and every closed loop it times tracks (no robot leaves the envelope), a check that fails on the
gains the Panda row once had."""

import dataclasses
import json
import sys
from pathlib import Path

import pytest
import torch

from arnac_torch.paper import GAINS

# The benchmark is a script of the repository, not part of the installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench  # noqa: E402

#: each row's configuration, briefly: 20 ms (the Panda on λ = 5, K = 20 left the envelope at
#: 9-11 ms), 3 robots, eager (no compile)
BRIEF = {"T": 0.02, "batch": 3, "options": {"compile": False}}


def test_numpy_reference_loop_matches_the_batched_eager_loop():
    # Two molecules, 0.2 s (200 steps of eq. 20/22 with RK4): the two loops share no code.
    devs = bench.check_numpy(n=2, T=0.2, paths=("eager",))
    assert set(devs) == {"eager"}
    assert devs["eager"] < 1e-9


@pytest.mark.parametrize("row", bench.ROLLOUT_ROWS, ids=lambda r: r.row)
def test_every_timed_row_tracks(row):
    for variant, v in row.variants.items():
        try:
            result = bench.run_variant(row, variant, **BRIEF)
        except bench.Unavailable as exc:
            pytest.skip(f"{row.row} [{variant}]: {exc}")
        if v.timed:
            assert result["diverged"] == 0, (row.row, variant, result)
            assert result["value"] > 0
        else:  # run for its time of divergence only: it must still diverge to be worth it
            assert result["diverged"] == BRIEF["batch"] and result["value"] is None


def test_the_two_link_rows_have_the_paper_gains():
    exp = bench.experiment("paper", ())
    assert dataclasses.astuple(exp.gains)[:-1] == dataclasses.astuple(GAINS)
    c = bench.case(bench.ROLLOUT_ROWS[0], "compiled", batch=2, T=0.01)
    assert torch.equal(c.controller.lam.double(), torch.tensor(GAINS.lam, dtype=torch.float64))


def test_the_check_catches_the_old_panda_gains():
    # λ = 5, K = 20 on every joint (the Panda row before configs/panda.yaml's gains rule): the
    # same brief run reports every robot diverged, and the benchmark's verdict names the row.
    old = ("gains.rule=null", "gains.lam=5", "gains.k=20", "gains.kp=100", "gains.kd=20",
           "gains.kc=100", "gains.kt=20")  # fmt: skip
    row = bench.rollout_row("panda_nnbc_b50")
    row = dataclasses.replace(row, variants={"crba": bench.Variant(overrides=old)})
    try:
        result = bench.run_variant(row, "crba", **BRIEF)
    except bench.Unavailable as exc:
        pytest.skip(str(exc))
    assert result["diverged"] == BRIEF["batch"] and result["diverged_at"] <= 0.02
    rows = [{"row": row.row, "batch": 3, "variants": {"crba": result}}]
    (line,) = bench.divergence_lines(rows)
    assert line.startswith("bench: row panda_nnbc_b50 [crba]: 3 of 3 robots diverged")


def test_compare_matches_rows_and_reads_the_old_layout(tmp_path, capsys):
    old = {"rollout": [{"batch": 50, "molecule_steps_per_s": 1e6}],
           "compile_seconds": {"cold": 30.0, "warm": 5.0}}  # fmt: skip
    new = {"rows": [
        {"row": "two_link_nnbc_b50", "unit": "molecule-steps/s", "better": "higher", "variants": {
            "compiled": {"value": 2e6}, "eager": {"value": 6e4}}},
        {"row": "compile_two_link_b2", "unit": "s", "better": "lower", "variants": {
            "cold": {"value": 15.0}, "warm": {"value": 5.0}}},
    ]}  # fmt: skip
    lines = bench.compare(old, new)
    assert "2.00x" in lines[1] and lines[1].startswith("two_link_nnbc_b50")
    assert lines[2].split()[1:3] == ["eager", "-"]  # no old value: no ratio
    assert "2.00x" in lines[3] and "1.00x" in lines[4]
    assert bench.values(new) == {("two_link_nnbc_b50", "compiled"): 2e6,
                                 ("two_link_nnbc_b50", "eager"): 6e4,
                                 ("compile_two_link_b2", "cold"): 15.0,
                                 ("compile_two_link_b2", "warm"): 5.0}  # fmt: skip
    # an old run in the row format: what else changed is said beside the ratio
    again = {"rows": [dict(new["rows"][0], T=0.5, variants={
        "compiled": {"value": 1e6, "backend": "eager", "diverged": 3}})]}  # fmt: skip
    line = bench.compare(again, dict(new, rows=[dict(new["rows"][0], T=2.0)]))[1]
    assert line.endswith("(T 0.5 -> 2.0; old: 3 diverged)") and "2.00x" in line
    path = tmp_path / "old.json"
    path.write_text("{not json")
    assert bench.main(["--compare", str(path)]) == 2
    assert capsys.readouterr().err.startswith(f"bench: --compare {path}: cannot read it")
    assert bench.main(["--rows", "no_such_row"]) == 2
    assert "no such row" in capsys.readouterr().err
    json.dumps(new)  # the row format is plain JSON


def test_a_variant_is_one_line_and_runs_beside_the_others():
    # e.g. another forward dynamics later: here a second CRBA variant whose case is rebuilt by
    # `prepare` with eager options; both run on the same networks and give the same robots.
    row = bench.rollout_row("panda_nnbc_b50")
    row = dataclasses.replace(row, variants={**row.variants, "crba_prepared": bench.Variant(
        prepare=lambda c: c.replace(options={**c.options, "compile": False}))})  # fmt: skip
    try:
        runs = [bench.run_variant(row, name, **BRIEF) for name in row.variants]
    except bench.Unavailable as exc:
        pytest.skip(str(exc))
    assert [r["diverged"] for r in runs] == [0, 0]
    assert [r["backend"] for r in runs] == ["eager", "eager"]


def test_main_writes_rows_and_an_untimed_divergence_does_not_fail_it(tmp_path, capsys):
    # The xArm7 row, eager: RK4 at one step diverges (run for that only), the other two track.
    out = tmp_path / "bench.json"
    before = torch.get_default_dtype()
    code = bench.main(["--quick", "--rows", "xarm7_pd_b1", "--json", str(out)])
    assert torch.get_default_dtype() == before  # main's float64 default does not leak
    result = json.loads(out.read_text())
    if not result["rows"][0]["variants"] or any(
        "unavailable" in v for v in result["rows"][0]["variants"].values()
    ):
        pytest.skip("example-robot-data missing")
    assert code == 0
    (row,) = result["rows"]
    assert (row["row"], row["T"], row["batch"], row["unit"]) == ("xarm7_pd_b1", 0.05, 1, "ms/step")
    assert [v["diverged"] for v in row["variants"].values()] == [1, 0, 0]
    assert [v["value"] is None for v in row["variants"].values()] == [True, False, False]
    err = capsys.readouterr().err.splitlines()
    assert any(line.endswith("xarm7_pd_b1 [rk4_auto] B = 1, T = 0.05 s: start") for line in err)
    assert any(line.endswith("ms/step, diverged 0 of 1") for line in err)
