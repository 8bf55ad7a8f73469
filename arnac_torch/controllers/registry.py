"""The controller registry: every controller name a run can deploy, registered once.

An entry says how to build the controller from a run's gains (and its robot, and a network for
the adaptive ones), what to call it in tables and figures, its colour, and its place in the
ablation. Config validation, the experiment, ``train``, results.md, the figures, TensorBoard and
the ablation report all read it from here.

Adding a controller is one file with a :class:`~arnac_torch.controllers.Controller` subclass plus
one :func:`register` call; list the module in a config's ``plugins`` so that the command line
imports it, and the name works in ``baselines.controllers``::

    register(Entry("my_pd", lambda g, robot, net: MyPD(g.kp, g.kd), label="my PD"))

Names that come from pretraining: the method ``m`` of :mod:`arnac_torch.optim` deploys the
controller :func:`controller_name` ``(m)`` (``arnac`` for ``acroa``, the method's own name
otherwise) and its ablation twin ``<name>_frozen`` (X = 0); :func:`lookup` makes an entry for
them on demand.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from ..paper import Gains
from .adaptive_rbf import AdaptiveRBF
from .base import Controller, gain
from .ctc import ComputedTorque
from .pd import PD

#: (gains, robot, network or None) -> the controller. ``gains`` is any object with the fields
#: of :class:`arnac_torch.paper.Gains` (the config's ``gains`` section is one).
Builder = Callable[[Gains, Any, Any], Controller]

#: Network sources: None (no network), ``"random"`` (the nnbc draws, one per seed) or
#: ``"pretrained"`` (the networks of the entry's pretraining ``method``).
NETWORK_SOURCES = (None, "random", "pretrained")


@dataclass(frozen=True)
class Entry:
    """One registered controller."""

    name: str
    build: Builder
    label: str = ""  # short name for figures and legends (default: the name)
    title: str = ""  # name in results.md tables (default: the label)
    colour: str | None = None  # a matplotlib colour; None: the next free one of EXTRA_COLOURS
    network: str | None = None  # see NETWORK_SOURCES
    method: str | None = None  # the pretraining method whose networks a "pretrained" one uses
    frozen: bool = False  # a network never adapted (X = 0): drawn hatched beside its twin
    #: ablation: what this step adds to the law, and (other controller, what the difference
    #: measures) in order of preference; ``adds=None``: not an ablation step.
    adds: str | None = None
    against: tuple[tuple[str, str], ...] = ()
    #: the fields of the run's gains the builder reads: what ``tune`` may change (a user's
    #: controller without them cannot be tuned)
    gains: tuple[str, ...] = ()
    tuned: bool = False  # a ``<name>_tuned`` row: the twin's law with tuned gains

    def __post_init__(self) -> None:
        if self.network not in NETWORK_SOURCES:
            raise ValueError(f"controller {self.name!r}: network must be one of {NETWORK_SOURCES}")
        if (self.network == "pretrained") != (self.method is not None):
            raise ValueError(f"controller {self.name!r}: a pretrained network needs its method")
        object.__setattr__(self, "label", self.label or self.name)
        object.__setattr__(self, "title", self.title or self.label)


#: Colours for controllers that bring none, in order of first appearance.
EXTRA_COLOURS = ("tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")

_REGISTRY: dict[str, Entry] = {}


def register(entry: Entry, *, replace_existing: bool = False) -> Entry:
    """Add a controller; a name registered already is an error unless ``replace_existing``."""
    if entry.name in _REGISTRY and not replace_existing:
        raise ValueError(f"controller {entry.name!r} is registered already")
    _REGISTRY[entry.name] = entry
    return entry


def unregister(name: str) -> None:
    """Remove a registered controller (for tests and interactive sessions)."""
    _REGISTRY.pop(name, None)


# -- pretraining names -------------------------------------------------------------------------
def controller_name(method: str) -> str:
    """The deployed controller of a pretraining method: ``arnac`` for ACROA (the paper's
    name), the method's own name otherwise (``grad``, ``cmaes``, ...)."""
    return "arnac" if method == "acroa" else method


def method_of(controller: str) -> str:
    """The pretraining method behind a deployed controller (inverse of :func:`controller_name`;
    ``arnac_frozen`` -> ``acroa``)."""
    base = controller.removesuffix(TUNED_SUFFIX).removesuffix("_frozen")
    return "acroa" if base == "arnac" else base


def pretrained_names(methods: Iterable[str]) -> list[str]:
    """Every controller name the pretraining ``methods`` make valid (the controller and its
    ``_frozen`` twin per method)."""
    return [n for m in methods for n in (controller_name(m), f"{controller_name(m)}_frozen")]


#: The row of a controller whose gains ``tune`` chose: ``pd`` -> ``pd_tuned``.
TUNED_SUFFIX = "_tuned"


def tuned_name(name: str) -> str:
    return name + TUNED_SUFFIX


def _tuned_entry(twin: Entry) -> Entry:
    """``<name>_tuned``: the twin's builder, network and colour (drawn beside it, dotted)."""
    return Entry(
        tuned_name(twin.name),
        twin.build,
        label=f"{twin.label} tuned",
        title=f"{twin.title}, tuned gains",
        colour=twin.colour,
        network=twin.network,
        method=twin.method,
        frozen=twin.frozen,
        gains=twin.gains,
        tuned=True,
    )


def _pretrained_entry(name: str) -> Entry:
    method, frozen = method_of(name), name.endswith("_frozen")
    if frozen:
        twin = lookup(controller_name(method), (method,))
        return Entry(
            name,
            _adaptive(frozen=True),
            label=f"{twin.label} frozen",
            title=f"{twin.label} frozen (X = 0)",
            colour=twin.colour,
            network="pretrained",
            method=method,
            frozen=True,
            gains=FROZEN_GAINS,
            adds=f"+ the {method}-pretrained network, never adapted (X = 0)",
            against=(
                ("robust", "the pretrained network"),
                ("nnbc_frozen", f"{method} over a random network"),
            ),
        )
    return Entry(
        name,
        _adaptive(),
        title=f"{name} ({method} init)",
        network="pretrained",
        method=method,
        gains=ADAPTIVE_GAINS,
        adds=f"{method}-pretrained network + online adaptation",
        against=((f"{name}_frozen", "adaptation"), ("nnbc", f"{method} pretraining")),
    )


def lookup(name: str, methods: Sequence[str] = (), *, optimisers: Sequence[str] = ()) -> Entry:
    """The entry of ``name``; names of pretrained controllers are valid only for the
    pretraining ``methods`` of the run. An unknown name raises ValueError with the valid ones
    (or, for a pretrained name of one of the ``optimisers`` that is not among ``methods``, says
    that its method did not run)."""
    if name.endswith(TUNED_SUFFIX) and name.removesuffix(TUNED_SUFFIX):
        return _tuned_entry(lookup(name.removesuffix(TUNED_SUFFIX), methods, optimisers=optimisers))
    valid_pretrained = pretrained_names(methods)
    entry = _REGISTRY.get(name)
    if entry is not None and (entry.network != "pretrained" or name in valid_pretrained):
        return entry
    if name in valid_pretrained:
        return _pretrained_entry(name)
    if entry is not None or method_of(name) in optimisers:  # pretrained; its method did not run
        raise ValueError(
            f"{name!r} deploys the network of pretraining method {method_of(name)!r}, which is "
            f"not in pretrain.methods {list(methods)}"
        )
    valid = names(methods)
    close = difflib.get_close_matches(name, valid, n=1)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise ValueError(f"unknown controller {name!r}; {hint}valid: {', '.join(valid)}")


def names(methods: Sequence[str] = ()) -> list[str]:
    """Every name a run with these pretraining ``methods`` may deploy, in registry order."""
    static = [n for n, e in _REGISTRY.items() if e.network != "pretrained"]
    return static + [n for n in pretrained_names(methods) if n not in static]


def entries() -> list[Entry]:
    """The registered entries, in registration order (the ablation's order for its steps)."""
    return list(_REGISTRY.values())


def known(name: str) -> Entry | None:
    """The entry of a name seen in a finished run (any method), or None: for reports."""
    try:
        return lookup(name, (method_of(name),))
    except ValueError:
        return None


def order(names_: Iterable[str]) -> list[str]:
    """``names_`` in registry order (the ablation's for its steps), unknown names last, each
    ``<name>_tuned`` right after its ``<name>``."""
    names_ = list(names_)
    rank = {n: i for i, n in enumerate(_REGISTRY)}

    def key(n: str) -> tuple:  # a tuned row right after its twin
        base = n.removesuffix(TUNED_SUFFIX) if n.endswith(TUNED_SUFFIX) else n
        return (rank.get(base, len(rank)), n != base, names_.index(n))

    return sorted(names_, key=key)


def label(name: str) -> str:
    entry = known(name)
    return entry.label if entry else name


def title(name: str) -> str:
    entry = known(name)
    return entry.title if entry else name


def colour(name: str, names_: Sequence[str] = ()) -> str:
    """A controller's colour, the same in every figure of a run; names without one get the
    next of :data:`EXTRA_COLOURS` in the order of ``names_``."""
    entry = known(name)
    if entry is not None and entry.colour is not None:
        return entry.colour
    extras = [n for n in names_ if (known(n) is None or known(n).colour is None)]
    index = extras.index(name) if name in extras else len(extras)
    return EXTRA_COLOURS[index % len(EXTRA_COLOURS)]


def build(name: str, gains: Gains, robot: Any, network: Any = None, methods=()) -> Controller:
    """The controller ``name`` with a run's ``gains`` on ``robot`` (and ``network`` for the
    adaptive ones)."""
    entry = lookup(name, methods if methods else (method_of(name),))
    if entry.network is not None and network is None:
        raise ValueError(f"controller {name!r} needs a network")
    return entry.build(gains, robot, network)


# -- the built-in controllers ------------------------------------------------------------------
#: The gains each built-in law reads (Entry.gains): the adaptive law with and without
#: adaptation; X does nothing in a frozen one.
ADAPTIVE_GAINS = ("lam", "k", "adaptation_rate", "k_sigma", "k_u")
FROZEN_GAINS = ("lam", "k", "k_sigma", "k_u")


def _adaptive(*, frozen: bool = False, network: bool = True, robust: bool = True) -> Builder:
    """The RBF adaptive law (eqs. 20, 22) with the run's Λ, K, X, k_σ, k_u; ``frozen``: X = 0;
    ``network=False``: no Ŵᵀφ term; ``robust=False``: k_σ = k_u = 0."""

    def build_(g: Gains, robot, net) -> AdaptiveRBF:
        if not network:
            return AdaptiveRBF.from_gains(g, None, robust=robust, dof=robot.dof)
        return AdaptiveRBF.from_gains(g, net, frozen=frozen)

    return build_


def _pd_matched(g: Gains, robot, net) -> PD:
    """PD with K_p = KΛ, K_d = K: the adaptive law's linear feedback written as PD."""
    lam, k = gain("lam", g.lam), gain("k", g.k)
    shape = (*torch.broadcast_shapes(lam.shape, k.shape)[:-1], robot.dof)  # [n] or [B, n]
    return PD((k * lam).expand(shape), k.expand(shape))


for _entry in (
    # the nominal model: the plant without friction (and it never sees the payload or u)
    Entry(
        "ctc",
        lambda g, robot, net: ComputedTorque(g.kc, g.kt, model=robot.without_friction()),
        label="CTC",
        title="CTC (eq. 32)",
        colour="tab:red",
        gains=("kc", "kt"),
    ),
    Entry(
        "pd",
        lambda g, robot, net: PD(g.kp, g.kd),
        label="PD",
        title="PD (eq. 34)",
        colour="tab:orange",
        gains=("kp", "kd"),
    ),
    # the ablation (issue 14), in its order: the same law and gains with terms switched off
    Entry(
        "linear",
        _adaptive(network=False, robust=False),
        label="linear Kδ",
        colour="0.55",
        gains=("lam", "k"),
        adds="Kδ = K(ε̇ + Λε) alone: the linear feedback every RBF controller shares",
    ),
    Entry(
        "robust",
        _adaptive(network=False),
        label="Kδ + sgn δ",
        title="Kδ + sgn term",
        colour="0.35",
        gains=FROZEN_GAINS,
        adds="+ the robust term (k_σ + k_u) sgn δ",
        against=(("linear", "the sgn term"),),
    ),
    Entry(
        "pd_matched",
        _pd_matched,
        label="PD, K_p = KΛ, K_d = K",
        colour="peru",
        gains=("lam", "k"),
        adds="PD with K_p = KΛ, K_d = K: the linear law written as PD (a check: equals linear)",
        against=(("linear", "nothing: the same law"),),
    ),
    Entry(
        "nnbc_frozen",
        _adaptive(frozen=True),
        label="NNBC frozen",
        title="NNBC frozen (X = 0)",
        colour="tab:blue",
        network="random",
        frozen=True,
        gains=FROZEN_GAINS,
        adds="+ a random network Ŵᵀφ, never adapted (X = 0)",
        against=(("robust", "a random network"),),
    ),
    Entry(
        "arnac_frozen",
        _adaptive(frozen=True),
        label="ARNAC frozen",
        title="ARNAC frozen (X = 0)",
        colour="tab:green",
        network="pretrained",
        method="acroa",
        frozen=True,
        gains=FROZEN_GAINS,
        adds="+ the ACROA-pretrained network, never adapted (X = 0)",
        against=(
            ("robust", "the pretrained network"),
            ("nnbc_frozen", "ACROA over a random network"),
        ),
    ),
    Entry(
        "nnbc",
        _adaptive(),
        label="NNBC",
        title="NNBC (random init)",
        colour="tab:blue",
        network="random",
        gains=ADAPTIVE_GAINS,
        adds="random network + online adaptation (eq. 22): the paper's NNBC",
        against=(("nnbc_frozen", "adaptation"), ("robust", "network + adaptation")),
    ),
    Entry(
        "arnac",
        _adaptive(),
        label="ARNAC",
        title="ARNAC (ACROA init)",
        colour="tab:green",
        network="pretrained",
        method="acroa",
        gains=ADAPTIVE_GAINS,
        adds="ACROA network + online adaptation: the full method",
        against=(("arnac_frozen", "adaptation"), ("nnbc", "ACROA pretraining")),
    ),
    Entry(
        "grad_frozen",
        _adaptive(frozen=True),
        label="grad frozen",
        title="grad frozen (X = 0)",
        colour="tab:purple",
        network="pretrained",
        method="grad",
        frozen=True,
        gains=FROZEN_GAINS,
        adds="+ the gradient-pretrained network, never adapted (X = 0)",
        against=(("robust", "the pretrained network"), ("arnac_frozen", "gradient over ACROA")),
    ),
    Entry(
        "grad",
        _adaptive(),
        label="grad-pretrained",
        title="grad (gradient init)",
        colour="tab:purple",
        network="pretrained",
        method="grad",
        gains=ADAPTIVE_GAINS,
        adds="gradient-pretrained network + online adaptation",
        against=(("grad_frozen", "adaptation"), ("arnac", "gradient over ACROA pretraining")),
    ),
):
    register(_entry)
del _entry

__all__ = [
    "Entry",
    "EXTRA_COLOURS",
    "build",
    "colour",
    "controller_name",
    "entries",
    "label",
    "lookup",
    "method_of",
    "names",
    "order",
    "pretrained_names",
    "register",
    "title",
    "tuned_name",
    "unregister",
]
