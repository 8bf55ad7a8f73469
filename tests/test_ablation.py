"""The ablation controllers (arnac_torch.pipeline.ablation): the same law and gains as arnac, terms
off.

linear = PD with K_p = KΛ, K_d = K; robust with k_σ = k_u = 0 = linear; a frozen network keeps
Ŵ(0) through a whole rollout (compiled path included); on two_link and on the Panda; the
report and the figure of a run with the ablation.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from arnac_torch import simulate
from arnac_torch.controllers import PD, AdaptiveRBF, network_input
from arnac_torch.controllers.rbfnn import rbf_features
from arnac_torch.paper import Gains
from arnac_torch.pipeline import ablation
from arnac_torch.pipeline.config import ConfigError
from arnac_torch.pipeline.experiment import Experiment
from arnac_torch.pipeline.experiment import load as load_config
from arnac_torch.pipeline.train import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.yaml"
D64 = torch.float64
ABLATION = "[ctc, pd, pd_matched, linear, robust, nnbc, nnbc_frozen, arnac_frozen, grad_frozen]"


def experiment(config: str | Path = TINY, *overrides: str) -> Experiment:
    return Experiment(load_config(config, [f"baselines.controllers={ABLATION}", *overrides]))


def random_states(batch: int, n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(batch, n, generator=g, dtype=D64) * 2 - 1
    qd = torch.rand(batch, n, generator=g, dtype=D64) * 4 - 2
    reference = torch.rand(batch, 3, n, generator=g, dtype=D64) * 2 - 1
    return q, qd, reference


@pytest.mark.parametrize(
    "config",
    [TINY, pytest.param(ROOT / "configs" / "panda.yaml", marks=pytest.mark.slow)],
    ids=["two_link", "panda"],
)
def test_linear_is_pd_with_k_lambda_and_k(config):
    exp = experiment(config)
    n = exp.robot.dof
    linear, matched = exp.controller("linear"), exp.controller("pd_matched")
    lam = torch.as_tensor(exp.config.gains.lam, dtype=D64).expand(n)
    k = torch.as_tensor(exp.config.gains.k, dtype=D64).expand(n)
    by_hand = PD(kp=(k * lam).tolist(), kd=k.tolist())  # independent of Experiment's rule
    assert isinstance(matched, PD)
    torch.testing.assert_close(matched.kp, by_hand.kp, rtol=0, atol=0)
    torch.testing.assert_close(matched.kd, by_hand.kd, rtol=0, atol=0)
    q, qd, ref = random_states(64, n, 1)
    tau_linear, state, y_hat = linear.step((), q, qd, ref, 1e-3)
    assert state == () and y_hat is None
    tau_pd, _, _ = by_hand.step((), q, qd, ref, 1e-3)
    # K(ε̇ + Λε) and KΛε + Kε̇ are one law; the order of the float operations differs
    torch.testing.assert_close(tau_linear, tau_pd, rtol=1e-14, atol=1e-11)
    # ... and so are their closed loops, on the full scenario
    spec = exp.spec.replace(T=0.2)
    a = simulate(linear, spec, compile=False)
    b = simulate(matched, spec, compile=False)
    torch.testing.assert_close(a.q, b.q, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.rmse, b.rmse, rtol=1e-11, atol=0)


def test_robust_without_robust_gains_is_linear_exactly():
    exp = experiment()
    gains = Gains(lam=exp.config.gains.lam, k=exp.config.gains.k, k_sigma=0.0, k_u=0.0)
    robust_zero = AdaptiveRBF.from_gains(gains, None, dof=2)
    assert robust_zero.robust_gain == 0.0
    spec = exp.spec.replace(T=0.3)
    a = simulate(robust_zero, spec, compile=False)
    b = simulate(exp.controller("linear"), spec, compile=False)
    assert torch.equal(a.q, b.q) and torch.equal(a.tau, b.tau)
    # and the paper's k_σ + k_u = 1 does change the torque: the term is there
    c = simulate(exp.controller("robust"), spec, compile=False)
    assert not torch.equal(a.tau, c.tau)
    e, ed = c.reference[..., 0, :] - c.q, c.reference[..., 1, :] - c.qd
    delta = ed + torch.tensor(exp.config.gains.lam, dtype=D64) * e
    k = torch.tensor(exp.config.gains.k, dtype=D64)
    torch.testing.assert_close(c.tau, k * delta + torch.sign(delta), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize(
    "compile", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["eager", "compiled"]
)
def test_frozen_network_keeps_its_weights_through_a_rollout(compile):
    exp = experiment()
    networks = exp.random_networks([3, 4, 5])
    w0 = networks.weights.detach().clone()
    frozen = exp.controller("arnac_frozen", networks)
    assert frozen.adaptation_rate == 0.0 and frozen.robust_gain == 1.0
    spec = exp.spec.replace(T=2.0)  # 2001 steps: the compiled path runs (AUTO_MIN_STEPS)
    run = simulate(frozen, spec, batch=3, compile=compile)
    if compile:
        assert run.backend == "compiled"
    # ŷ = Ŵ(0)ᵀφ(ϑ) at every recorded sample: the weights never moved
    e, ed = run.error, run.reference[..., 1, :] - run.qd
    theta = network_input(e, ed, run.reference)
    phi = rbf_features(
        theta,
        networks.centres.detach()[:, None],
        networks.widths.detach()[:, None],
        networks.width_floor,
    )
    expected = (phi.unsqueeze(-1) * w0[:, None]).sum(-2)
    torch.testing.assert_close(run.y_hat, expected, rtol=1e-12, atol=1e-12)
    assert torch.equal(networks.weights.detach(), w0)
    # the step returns the very state it was given
    state = frozen.init_state(3, D64, "cpu")
    q, qd, ref = random_states(3, 2, 7)
    _, next_state, _ = frozen.step(state, q, qd, ref, 1e-3)
    assert next_state[0] is state[0]
    # the adapted twin does move them: the difference is the adaptation
    adapted = simulate(exp.controller("arnac", networks), spec, batch=3, compile=compile)
    assert not torch.allclose(adapted.y_hat, run.y_hat)


def test_ablation_controllers_on_panda_have_per_joint_gains():
    exp = experiment(ROOT / "configs" / "panda.yaml")
    spec = exp.spec.replace(T=0.05)
    networks = exp.random_networks([0, 1])
    for name in ("linear", "robust", "pd_matched", "nnbc_frozen"):
        controller = exp.controller(name, networks if "frozen" in name else None)
        run = simulate(controller, spec, batch=2 if "frozen" in name else 1, compile=False)
        assert run.rmse.shape[-1] == 7 and bool(torch.isfinite(run.rmse).all()), name
    part = exp.linear_part("linear")
    k = exp.config.gains.k  # panda.yaml: K per joint, Λ = 5 for every joint
    assert exp.config.gains.lam == 5.0 and len(k) == 7
    assert part.stiffness == pytest.approx([5.0 * v for v in k])
    assert part.damping == pytest.approx(list(k))
    ctc = exp.linear_part("ctc")
    m = exp.robot.mass_matrix(torch.tensor(exp.spec.q0, dtype=D64)).diagonal()
    assert ctc.stiffness == pytest.approx((100.0 * m).tolist())
    assert ctc.damping == pytest.approx((20.0 * m).tolist())


@pytest.mark.parametrize(
    ("controllers", "methods", "message"),
    [
        (
            "[arnac_frozen]",
            "[grad]",
            "config key 'baselines.controllers': 'arnac_frozen' deploys the network of "
            "pretraining method 'acroa', which is not in pretrain.methods ['grad']",
        ),
        (
            "[linar]",
            "[acroa]",
            "config key 'baselines.controllers': unknown name 'linar'; did you mean 'linear'? "
            "valid: ctc, pd, linear, robust, pd_matched, nnbc_frozen, nnbc, arnac_frozen",
        ),
        (
            "[arnac]",
            "[acroa]",
            "config key 'baselines.controllers': 'arnac' is deployed by pretrain.methods "
            "already (its method 'acroa'); list only other controllers here",
        ),
        ("[linear, linear]", "[acroa]", "config key 'baselines.controllers' repeats a name"),
    ],
)
def test_bad_ablation_configs(controllers, methods, message):
    with pytest.raises(ConfigError) as info:
        load_config(TINY, [f"baselines.controllers={controllers}", f"pretrain.methods={methods}"])
    assert str(info.value) == message


@pytest.mark.slow
def test_run_with_the_ablation_reports_it(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "--config",
            str(TINY),
            "--out",
            str(out),
            "--quiet",
            "--set",
            f"baselines.controllers={ABLATION}",
        ]
    )
    assert code == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    deployed = list(metrics["controllers"])
    assert set(ablation.ORDER) <= set(deployed)
    for name, entry in metrics["controllers"].items():
        assert len(entry["linear_part"]["stiffness"]) == 2, name
    assert metrics["controllers"]["linear"]["linear_part"] == {
        "stiffness": [550.0, 200.0],
        "damping": [55.0, 40.0],
        "form": "KΛ, K",
    }
    assert metrics["controllers"]["pd"]["linear_part"]["stiffness"] == [1400.0, 800.0]
    for name in ("linear", "pd_matched"):
        assert metrics["controllers"][name]["rmse"] == pytest.approx(
            metrics["controllers"]["linear"]["rmse"], rel=1e-10
        )
    results = (out / "results.md").read_text()
    section = results[results.index("## Ablation") : results.index("## What the tables say")]
    rows = [line for line in section.splitlines() if line.startswith("| ")][1:]
    steps = [row.split(" | ")[0].strip("| ") for row in rows[: len(ablation.ORDER)]]
    assert steps == [str(i) for i in range(1, len(ablation.ORDER) + 1)]
    names = [row.split(" | ")[1] for row in rows[: len(ablation.ORDER)]]
    assert names[0] == "linear Kδ" and names[6] == "ARNAC (ACROA init)"
    assert "- robust vs linear (the sgn term): joint 1 " in section
    assert "- arnac vs nnbc (ACROA pretraining): joint 1 " in section
    assert "| PD (eq. 34) | 1400 | 800 | 35 | 20 | K_p, K_d |" in section
    assert "The PD comparison, joint by joint:" in section
    png = out / "figures" / "ablation.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_extends_merges_sections_and_keeps_its_own_name(tmp_path):
    config = load_config(ROOT / "configs" / "ablation.yaml")
    paper = load_config(ROOT / "configs" / "paper.yaml")
    assert config.name == "ablation"
    assert config.baselines.controllers[:2] == ["ctc", "pd"]
    assert config.baselines.nnbc_seeds == paper.baselines.nnbc_seeds
    mine, theirs = config.to_dict(), paper.to_dict()
    assert {k for k in mine if mine[k] != theirs[k]} == {"name", "baselines"}
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ConfigError, match=r"b.yaml: 'extends: a.yaml' makes a cycle"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(ConfigError, match=r"c.yaml: extends: config file not found: .*nowhere"):
        load_config(tmp_path / "c.yaml")


@pytest.mark.parametrize(
    ("pd", "matched", "verdict"),
    [
        (
            0.02,
            0.07,
            "PD (0.02000) beats ARNAC (0.03000) only with its own gains: with ARNAC's "
            "linear gains it has 0.07000, 2.33× ARNAC's RMSE.",
        ),
        (
            0.02,
            0.025,
            "PD beats ARNAC (0.03000) with its own gains (0.02000) and with ARNAC's "
            "linear gains (0.02500).",
        ),
        (
            0.04,
            0.07,
            "ARNAC (0.03000) beats PD with its own gains (0.04000) and with ARNAC's "
            "linear gains (0.07000).",
        ),
    ],
)
def test_pd_comparison_says_what_the_numbers_say(pd, matched, verdict):
    from metrics_factory import complete

    from arnac_torch.report.tables import ablation_markdown

    def entry(rmse, stiffness, damping):
        return {"rmse": [rmse], "linear_part": {"stiffness": [stiffness], "damping": [damping]}}

    metrics = complete(
        {
            "controllers": {
                "pd": entry(pd, 800.0, 20.0),
                "pd_matched": entry(matched, 200.0, 40.0),
                "arnac": entry(0.03, 200.0, 40.0),
            }
        }
    )
    lines = ablation_markdown(metrics)
    assert lines[-1] == (
        f"- joint 1: {verdict} PD's stiffness is 4× and its damping 0.5× those of ARNAC's "
        "linear part."
    )
