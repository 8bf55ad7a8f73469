"""Shared fixtures for the core test files."""

from __future__ import annotations

import functools
import inspect

import pytest
import torch

from arnac_torch import simulate
from arnac_torch.controllers import Controller


def _eager_simulate():
    """``simulate`` on its eager path: ``compile=False`` whenever the keyword exists."""
    if "compile" in inspect.signature(simulate).parameters:
        return functools.partial(simulate, compile=False)
    return simulate


@pytest.fixture
def sim():
    """The simulator to test (eager path)."""
    return _eager_simulate()


class ZeroTorque(Controller):
    """τ = 0: the free plant, for energy checks."""

    def step(self, state, q, qd, reference, dt):
        return torch.zeros_like(q), state, None


@pytest.fixture
def zero_torque():
    return ZeroTorque()
