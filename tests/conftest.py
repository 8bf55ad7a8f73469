"""Shared fixtures for the core test files."""

from __future__ import annotations

import pytest
import torch

from arnac_torch import simulate
from arnac_torch.controllers import Controller


def _eager(*args, **kwargs):
    """``simulate`` on its eager reference path; checks that this path really ran."""
    rollout = simulate(*args, compile=False, **kwargs)
    assert rollout.backend == "eager"
    return rollout


@pytest.fixture
def sim():
    """The simulator to test (eager path): ``sim(controller, spec=None, **changes)``."""
    return _eager


class ZeroTorque(Controller):
    """τ = 0: the free plant, for energy checks (any number of joints)."""

    def step(self, state, q, qd, reference, dt):
        return torch.zeros_like(q), state, None


@pytest.fixture
def zero_torque():
    return ZeroTorque()
