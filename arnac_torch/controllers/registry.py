"""The controller registry: every controller name a run can deploy, and how to build it.

An entry is a builder, the source of its network and the gains it reads, nothing else: how a
controller is named, coloured and ordered in the outputs lives in
:mod:`arnac_torch.report.style`, the ablation's steps in :mod:`arnac_torch.pipeline.ablation`.

Adding a controller is one file with a :class:`~arnac_torch.controllers.Controller` subclass plus
one :func:`register` call; list the module in a config's ``plugins`` so that the command line
imports it, and the name works in ``baselines.controllers``::

    register(Entry("my_pd", lambda g, robot, net: MyPD(g.kp, g.kd), gains=("kp", "kd")))

A deployed controller's name is parsed once, by :meth:`Variant.parse`: the pretraining method
``m`` of :mod:`arnac_torch.optim` deploys the controller :func:`controller_name` ``(m)``
(``arnac`` for ``acroa``, the method's own name otherwise) and its ablation twin
``<name>_frozen`` (X = 0); ``tune`` deploys ``<name>_tuned``. :func:`lookup` makes an entry for
them on demand.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from .. import names as _names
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

#: The name of a network never adapted (X = 0) and of a law whose gains ``tune`` chose.
FROZEN_SUFFIX = "_frozen"
TUNED_SUFFIX = "_tuned"


@dataclass(frozen=True)
class Variant:
    """What a deployed controller's name says, parsed once (:meth:`parse`): the law
    (``base``), whether its network is frozen (X = 0) and whether its gains are tuned."""

    base: str
    frozen: bool = False
    tuned: bool = False

    @classmethod
    def parse(cls, name: str) -> Variant:
        """``arnac_frozen_tuned`` -> Variant("arnac", frozen=True, tuned=True)."""
        tuned = name.endswith(TUNED_SUFFIX) and name != TUNED_SUFFIX
        rest = name.removesuffix(TUNED_SUFFIX) if tuned else name
        frozen = rest.endswith(FROZEN_SUFFIX) and rest != FROZEN_SUFFIX
        return cls(rest.removesuffix(FROZEN_SUFFIX) if frozen else rest, frozen, tuned)

    @property
    def name(self) -> str:
        return self.base + FROZEN_SUFFIX * self.frozen + TUNED_SUFFIX * self.tuned

    @property
    def untuned(self) -> Variant:
        """The row a tuned one is compared with (its law at the config's gains)."""
        return Variant(self.base, self.frozen)

    @property
    def method(self) -> str:
        """The pretraining method a pretrained controller of this name would use."""
        return "acroa" if self.base == "arnac" else self.base


@dataclass(frozen=True)
class Entry:
    """One registered controller: how to build it, from which network, reading which gains."""

    name: str
    build: Builder
    network: str | None = None  # see NETWORK_SOURCES
    method: str | None = None  # the pretraining method whose networks a "pretrained" one uses
    #: the fields of the run's gains the builder reads: what ``tune`` may change (a user's
    #: controller without them cannot be tuned)
    gains: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.network not in NETWORK_SOURCES:
            raise ValueError(f"controller {self.name!r}: network must be one of {NETWORK_SOURCES}")
        if (self.network == "pretrained") != (self.method is not None):
            raise ValueError(f"controller {self.name!r}: a pretrained network needs its method")

    @property
    def variant(self) -> Variant:
        return Variant.parse(self.name)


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
    return Variant.parse(controller).method


def pretrained_names(methods: Iterable[str]) -> list[str]:
    """Every controller name the pretraining ``methods`` make valid (the controller and its
    ``_frozen`` twin per method)."""
    return [n for m in methods for n in (controller_name(m), controller_name(m) + FROZEN_SUFFIX)]


def tuned_name(name: str) -> str:
    """The row of a controller whose gains ``tune`` chose: ``pd`` -> ``pd_tuned``."""
    return dataclasses.replace(Variant.parse(name), tuned=True).name


def _pretrained_entry(name: str) -> Entry:
    variant = Variant.parse(name)
    frozen = variant.frozen
    return Entry(
        name,
        _adaptive(frozen=frozen),
        network="pretrained",
        method=variant.method,
        gains=_names.FROZEN_GAINS if frozen else _names.ADAPTIVE_GAINS,
    )


def lookup(name: str, methods: Sequence[str] = (), *, optimisers: Sequence[str] = ()) -> Entry:
    """The entry of ``name``; names of pretrained controllers are valid only for the
    pretraining ``methods`` of the run. An unknown name raises ValueError with the valid ones
    (or, for a pretrained name of one of the ``optimisers`` that is not among ``methods``, says
    that its method did not run)."""
    variant = Variant.parse(name)
    if variant.tuned:  # the twin's builder, network and gains
        twin = lookup(variant.untuned.name, methods, optimisers=optimisers)
        return Entry(name, twin.build, twin.network, twin.method, twin.gains)
    valid_pretrained = pretrained_names(methods)
    entry = _REGISTRY.get(name)
    if entry is not None and (entry.network != "pretrained" or name in valid_pretrained):
        return entry
    if name in valid_pretrained:
        return _pretrained_entry(name)
    if entry is not None or variant.method in optimisers:  # pretrained; its method did not run
        raise ValueError(
            f"{name!r} deploys the network of pretraining method {variant.method!r}, which is "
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
    """The registered entries, in registration order."""
    return list(_REGISTRY.values())


def build(name: str, gains: Gains, robot: Any, network: Any = None, methods=()) -> Controller:
    """The controller ``name`` with a run's ``gains`` on ``robot`` (and ``network`` for the
    adaptive ones)."""
    entry = lookup(name, methods if methods else (method_of(name),))
    if entry.network is not None and network is None:
        raise ValueError(f"controller {name!r} needs a network")
    return entry.build(gains, robot, network)


# -- the built-in controllers ------------------------------------------------------------------
# The gains each built-in law reads (Entry.gains): arnac_torch.names (the adaptive law with and
# without adaptation: X does nothing in a frozen one).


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
        gains=_names.CTC_GAINS,
    ),
    Entry("pd", lambda g, robot, net: PD(g.kp, g.kd), gains=_names.PD_GAINS),
    # the ablation (issue 14): the same law and gains with terms switched off
    Entry("linear", _adaptive(network=False, robust=False), gains=_names.LINEAR_GAINS),
    Entry("robust", _adaptive(network=False), gains=_names.FROZEN_GAINS),
    Entry("pd_matched", _pd_matched, gains=_names.LINEAR_GAINS),
    Entry("nnbc_frozen", _adaptive(frozen=True), network="random", gains=_names.FROZEN_GAINS),
    Entry(
        "arnac_frozen",
        _adaptive(frozen=True),
        network="pretrained",
        method="acroa",
        gains=_names.FROZEN_GAINS,
    ),
    Entry("nnbc", _adaptive(), network="random", gains=_names.ADAPTIVE_GAINS),
    Entry("arnac", _adaptive(), network="pretrained", method="acroa", gains=_names.ADAPTIVE_GAINS),
    Entry(
        "grad_frozen",
        _adaptive(frozen=True),
        network="pretrained",
        method="grad",
        gains=_names.FROZEN_GAINS,
    ),
    Entry("grad", _adaptive(), network="pretrained", method="grad", gains=_names.ADAPTIVE_GAINS),
):
    register(_entry)
del _entry

__all__ = [
    "FROZEN_SUFFIX",
    "TUNED_SUFFIX",
    "Entry",
    "Variant",
    "build",
    "controller_name",
    "entries",
    "lookup",
    "method_of",
    "names",
    "pretrained_names",
    "register",
    "tuned_name",
    "unregister",
]
