"""Joint-torque controllers of paper §3–4 behind one interface (:mod:`.base`).

To add a law: one file with a :class:`Controller` subclass, plus one :func:`register` call
(:mod:`.registry`, where every controller name of a run lives).
"""

from __future__ import annotations

from ..paper import GAINS
from . import registry
from .adaptive_rbf import AdaptiveRBF, network_input
from .base import Controller, LinearPart, State, gain, tracking_errors
from .ctc import ComputedTorque
from .pd import PD
from .registry import Entry, register


def make_controller(name: str, *, robot, gains=None, network=None) -> Controller:
    """The registered controller ``name`` for ``robot``, with ``gains`` (default: the paper's,
    :data:`arnac_torch.paper.GAINS`) and ``network`` for the adaptive ones — exactly what a
    run deploys under that name. An unknown name lists the valid ones."""
    return registry.build(name, gains or GAINS, robot, network)


__all__ = [
    "PD",
    "AdaptiveRBF",
    "ComputedTorque",
    "Controller",
    "Entry",
    "LinearPart",
    "State",
    "gain",
    "make_controller",
    "network_input",
    "register",
    "registry",
    "tracking_errors",
]
