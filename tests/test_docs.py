"""The doctested examples of the public docstrings run (and stay true)."""

from __future__ import annotations

import doctest

import pytest

import arnac_torch
from arnac_torch import optim
from arnac_torch.controllers.base import Controller
from arnac_torch.sim.trajectory import SineSum

DOCUMENTED = {
    "load_robot": arnac_torch.load_robot,
    "optim.minimize": optim.minimize,
    "Controller.forward": Controller.forward,
    "SineSum.__call__": SineSum.__call__,
    "simulate": arnac_torch.simulate,
}


@pytest.mark.parametrize("name", DOCUMENTED)
def test_docstring_examples_run(name):
    finder = doctest.DocTestFinder(recurse=False)
    function = DOCUMENTED[name]
    tests = finder.find(function, name, globs=dict(function.__globals__))
    assert tests and tests[0].examples, f"{name} has no example"
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    for test in tests:
        runner.run(test)
    assert runner.failures == 0


def test_help_explains_the_step():
    text = Controller.step.__doc__ + arnac_torch.AdaptiveRBF.step.__doc__
    for words in ("[B, n]", "[B or 1, 3, n]", "Ŵ", "y_hat", "eq. 22"):
        assert words in text
