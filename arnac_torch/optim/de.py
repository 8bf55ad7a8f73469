"""Differential evolution (scipy's ``differential_evolution``) as an ask/tell :class:`Optimizer`.

scipy's solver is a function that calls the objective, not an ask/tell object. It runs on a
worker thread, and its vectorised objective is a hand-off: it passes the population it wants
evaluated (``ask()``) to the driving thread and blocks until ``tell()`` sends the values back.
Only one of the two threads runs at any time, so a run is exactly as deterministic as scipy's
and the objective itself always runs on the calling (main) thread. This makes DE a proper
ask/tell core, so :func:`~arnac_torch.optim.minimize_many` runs several seeds in lockstep
(one objective call per generation for all of them) like every other method. Only the public
scipy API is used. :meth:`close` (called by the loop) ends the worker. Why not simpler (issue
19, measured at D = 130, 8 000 rows): one direct ``differential_evolution`` call gives the same
result bit for bit and saves under ~3 ms per generation, but then scipy owns the loop, so seeds
could not share objective calls nor the common budget and callback; an own DE would be a second
copy of scipy's algorithm. The thread is the price of keeping scipy's.

Rule: ``vectorized=True``, ``updating="deferred"`` (the whole trial population is one batched
call), ``polish=False``, ``rng=numpy.random.default_rng(seed)``; scipy's defaults for
everything else (``strategy="best1bin"``, ``mutation=(0.5, 1)``, ``recombination=0.7``,
``tol=0.01``, ``atol=0``; when scipy's convergence test fires, the run ends early,
``stop_reason="converged"``). One deliberate change: the population size. scipy's default is a
multiplier, 15·D rows (1 950 for the paper's D = 130, i.e. 4 generations at 8 000 evaluations);
here ``popsize`` is the number of rows, default 50 (= ACROA's ``reac_num``), at least 5. The
initial population is scipy's default kind, a Latin hypercube (``scipy.stats.qmc``, drawn from
the same ``rng``), passed as ``init``. ``maxiter`` is set from the budget so that scipy never
stops on it before the loop's budget rule does.

scipy compares and averages the energies: a non-finite J is given to it as
:func:`finite_penalty` of the largest finite J seen so far.
"""

from __future__ import annotations

import math
import queue
import threading

import numpy as np
import torch
from torch import Tensor

from .base import DTYPE, Optimizer, penalise, register


class _Abort(Exception):
    """Raised inside scipy's objective to unwind the worker when the run is closed."""


@register
class DifferentialEvolution(Optimizer):
    name = "de"

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        super().__init__(lower, upper, seed=seed, budget=budget, **options)
        from scipy.optimize import differential_evolution
        from scipy.stats import qmc

        self.popsize = int(self.options["popsize"])
        rng = np.random.default_rng(self.seed)
        lo = self.lower.cpu().numpy()
        hi = self.upper.cpu().numpy()
        init = qmc.scale(qmc.LatinHypercube(d=self.dimension, rng=rng).random(self.popsize), lo, hi)
        kwargs = dict(
            bounds=list(zip(lo.tolist(), hi.tolist(), strict=True)),
            strategy=self.options["strategy"],
            maxiter=math.ceil(budget / self.popsize) + 1,
            popsize=1,  # ignored: the population is `init`
            tol=self.options["tol"],
            atol=self.options["atol"],
            mutation=self.options["mutation"],
            recombination=self.options["recombination"],
            rng=rng,
            polish=False,
            init=init,
            updating="deferred",
            vectorized=True,
        )
        self._worst_finite = -math.inf
        self._asks: queue.Queue = queue.Queue(maxsize=1)  # worker -> driver
        self._replies: queue.Queue = queue.Queue(maxsize=1)  # driver -> worker
        self._request: np.ndarray | None = None
        self._finished = False
        self.scipy_result = None
        self._thread = threading.Thread(
            target=self._work,
            args=(differential_evolution, kwargs),
            daemon=True,
            name=f"scipy-de-seed{self.seed}",
        )
        self._thread.start()
        self._receive()

    # --- worker side ----------------------------------------------------------------------------

    def _objective(self, x: np.ndarray) -> np.ndarray:
        self._asks.put(("ask", np.ascontiguousarray(np.atleast_2d(x.T))))
        reply = self._replies.get()
        if reply is None:
            raise _Abort
        return reply

    def _work(self, solver, kwargs) -> None:
        try:
            result = solver(self._objective, **kwargs)
        except _Abort:
            self._asks.put(("aborted", None))
        except BaseException as error:  # handed to the driving thread, raised there
            self._asks.put(("error", error))
        else:
            self._asks.put(("done", result))

    # --- driver side ----------------------------------------------------------------------------

    def _receive(self) -> None:
        kind, payload = self._asks.get()
        if kind == "ask":
            self._request = payload
            return
        self._request = None
        self._finished = True
        self._thread.join()
        if kind == "error":
            raise payload
        self.scipy_result = payload

    def _ask(self) -> Tensor:
        X = torch.as_tensor(self._request, dtype=DTYPE).to(self.lower.device)
        return torch.clamp(X, self.lower, self.upper)

    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        values, self._worst_finite = penalise(J, self._worst_finite)
        self._replies.put(values.cpu().numpy())
        self._receive()

    @property
    def done(self) -> bool:
        return self._finished

    def close(self) -> None:
        if not self._finished:
            self._finished = True
            self._replies.put(None)  # the worker is blocked in _objective: unwind it
            self._asks.get()  # its "aborted"
            self._thread.join()
            self._request = None
