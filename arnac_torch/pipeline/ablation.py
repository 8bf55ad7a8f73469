"""The ablation of the adaptive law: which of its terms makes ARNAC's tracking.

Every step is an ordinary controller (``baselines.controllers`` in a config, a controller of a
sweep cell), built by :meth:`arnac_torch.pipeline.experiment.Experiment.controller` from the *same*
law
(eq. 20 with the eq. 22 update) and the *same* gains as ``arnac``, with terms switched off:

==============  ================================================================================
``linear``      τ = Kδ, δ = ε̇ + Λε (no network, k_σ = k_u = 0)
``robust``      τ = Kδ + (k_σ + k_u) sgn δ
``pd_matched``  PD (eq. 34) with K_p = KΛ, K_d = K — the same feedback as ``linear``
``nnbc_frozen`` the nnbc networks (random), never adapted (X = 0)
``arnac_frozen`` the ACROA networks, never adapted (X = 0)
``nnbc``        random networks, adapted
``arnac``       ACROA networks, adapted: the full method
``grad_frozen`` / ``grad``  the same pair for gradient pretraining
==============  ================================================================================

:data:`STEPS` is that order with what each step adds and the comparisons that isolate it: the
results table, the figure and the docs read it from here (the controllers themselves are
registered in :mod:`arnac_torch.controllers.registry`, their names and colours in
:mod:`arnac_torch.report.style`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from ..controllers.registry import Variant


@dataclass(frozen=True)
class Step:
    """One controller of the ablation: what it adds, and against what that is measured."""

    name: str
    adds: str
    #: (other controller, what the difference from it measures), in order of preference
    against: tuple[tuple[str, str], ...] = ()


#: The ablation's steps, in its order.
STEPS: tuple[Step, ...] = (
    Step("linear", "Kδ = K(ε̇ + Λε) alone: the linear feedback every RBF controller shares"),
    Step("robust", "+ the robust term (k_σ + k_u) sgn δ", (("linear", "the sgn term"),)),
    Step(
        "pd_matched",
        "PD with K_p = KΛ, K_d = K: the linear law written as PD (a check: equals linear)",
        (("linear", "nothing: the same law"),),
    ),
    Step(
        "nnbc_frozen",
        "+ a random network Ŵᵀφ, never adapted (X = 0)",
        (("robust", "a random network"),),
    ),
    Step(
        "arnac_frozen",
        "+ the ACROA-pretrained network, never adapted (X = 0)",
        (("robust", "the pretrained network"), ("nnbc_frozen", "ACROA over a random network")),
    ),
    Step(
        "nnbc",
        "random network + online adaptation (eq. 22): the paper's NNBC",
        (("nnbc_frozen", "adaptation"), ("robust", "network + adaptation")),
    ),
    Step(
        "arnac",
        "ACROA network + online adaptation: the full method",
        (("arnac_frozen", "adaptation"), ("nnbc", "ACROA pretraining")),
    ),
    Step(
        "grad_frozen",
        "+ the gradient-pretrained network, never adapted (X = 0)",
        (("robust", "the pretrained network"), ("arnac_frozen", "gradient over ACROA")),
    ),
    Step(
        "grad",
        "gradient-pretrained network + online adaptation",
        (("grad_frozen", "adaptation"), ("arnac", "gradient over ACROA pretraining")),
    ),
)
ORDER: tuple[str, ...] = tuple(step.name for step in STEPS)
#: Controllers that only the ablation deploys; a run with any of them gets the ablation report.
ABLATION_ONLY = frozenset(
    {"linear", "robust", "pd_matched", *(n for n in ORDER if Variant.parse(n).frozen)}
)


def steps_present(names: Iterable[str]) -> list[Step]:
    """The steps among ``names``, in ablation order."""
    names = set(names)
    return [step for step in STEPS if step.name in names]


def is_ablation(names: Iterable[str]) -> bool:
    """Whether a run deployed any ablation-only controller."""
    return bool(ABLATION_ONLY & set(names))
