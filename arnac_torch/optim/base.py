"""The optimiser interface, the :class:`Result` type, the registry and the single driving loop.

An optimiser minimises a batched objective ``f(X [B, D]) -> J [B]`` (float64 tensors) inside a
box ``[lower, upper]`` (tensors ``[D]``); it knows nothing about robots. Each method is an
ask/tell :class:`Optimizer`; :func:`minimize` and :func:`minimize_many` are the one loop that
drives all of them: ask, ONE batched objective call, tell, record the history, call back.

Budget rule (every method): before each population the loop checks the rows evaluated so far;
the population is asked for and evaluated only while ``evaluations < budget``. The last
population may therefore overshoot the budget by at most its own size minus one row, so
``Result.evaluations <= budget + P - 1`` (``P`` = that population's rows; ACROA's populations
vary, 50..100 rows at ``reac_num=50``). A method may also stop earlier by itself (pycma's and
scipy's termination criteria, ACROA's ``patience``): ``Result.stop_reason`` says which.

Non-finite objective values (NaN, +inf, -inf: a diverged candidate) are replaced by +inf
before an optimiser sees them, so they rank below every finite value; the best point is the
first-seen row of lowest J. Libraries that need finite numbers (pycma, scipy) get a finite
penalty instead, see :func:`finite_penalty`.
"""

from __future__ import annotations

import math
import operator
import pickle
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import Tensor

from .options import OPTIONS, check_options, defaults
from .sampling import in_box

DTYPE = torch.float64

Objective = Callable[[Tensor], Tensor]
StatusCallback = Callable[[dict], "bool | None"]


@dataclass(frozen=True)
class History:
    """One entry per evaluated population (the initial population included)."""

    evaluations: list[int]  # objective rows evaluated so far, after each population
    best: list[float]  # best-so-far J after each population
    median: list[float]  # median J of the rows of that population (non-finite as +inf)
    seconds: list[float]  # wall seconds since the start of the run, after each population


@dataclass(frozen=True)
class Result:
    method: str
    seed: int
    x: Tensor  # [D] best evaluated point, inside the box
    fun: float  # its objective value (+inf if every row diverged)
    evaluations: int  # objective rows actually evaluated
    populations: int  # batched objective calls (rounds) this run took part in
    backward_passes: int  # gradient method: forward+backward passes; 0 for the others
    stop_reason: str  # "budget", "callback" or "converged" (the method stopped by itself)
    history: History
    options: dict[str, Any] = field(default_factory=dict)  # the options in effect, defaults too

    @property
    def seconds(self) -> float:
        """Wall seconds of the whole run (in lockstep: of all seeds together)."""
        return self.history.seconds[-1] if self.history.seconds else 0.0


METHODS: dict[str, type[Optimizer]] = {}


def register(cls: type[Optimizer]) -> type[Optimizer]:
    """Class decorator: make an :class:`Optimizer` available to :func:`minimize` by its name."""
    if cls.name in METHODS:
        raise ValueError(f"optimiser {cls.name!r} is already registered")
    METHODS[cls.name] = cls
    return cls


def methods() -> tuple[str, ...]:
    """The registered method names, e.g. ``("acroa", "cmaes", "de", "grad", "random")``."""
    return tuple(sorted(METHODS))


def get_method(method: str) -> type[Optimizer]:
    try:
        return METHODS[method]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown optimiser method {method!r}; valid methods: {', '.join(methods())}"
        ) from None


def as_box(lower, upper) -> tuple[Tensor, Tensor]:
    """Bounds as float64 tensors ``[D]``, checked: finite, same shape, ``lower < upper``."""
    lower = torch.as_tensor(lower).to(DTYPE)
    upper = torch.as_tensor(upper).to(device=lower.device, dtype=DTYPE)
    if lower.ndim != 1 or lower.shape != upper.shape or lower.numel() == 0:
        raise ValueError(
            "lower and upper must be non-empty 1-D tensors of the same shape [D], "
            f"got lower {list(lower.shape)} and upper {list(upper.shape)}"
        )
    if not (torch.isfinite(lower).all() and torch.isfinite(upper).all()):
        raise ValueError("lower and upper must be finite")
    bad = torch.nonzero(lower >= upper).flatten()
    if bad.numel():
        i = int(bad[0])
        raise ValueError(
            f"lower must be < upper everywhere, but at index {i}: "
            f"lower={lower[i].item()} >= upper={upper[i].item()}"
        )
    return lower, upper


def check_seed(seed) -> int:
    try:
        value = operator.index(seed)
    except TypeError:
        raise TypeError(f"seed must be an integer, got {seed!r}") from None
    if isinstance(seed, bool) or not 0 <= value < 2**63:
        raise ValueError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return value


def clean(values: Tensor) -> Tensor:
    """Non-finite J (NaN, ±inf: a diverged candidate) -> +inf, worse than any finite value."""
    return torch.where(torch.isfinite(values), values, torch.inf)


def finite_penalty(worst_finite: float) -> float:
    """The finite stand-in for a non-finite J given to libraries that need finite values.

    ``worst_finite`` is the largest finite J the optimiser has seen so far (this population
    included; ``-inf`` if none yet). The penalty is strictly larger: ``M + max(1, |M|)``
    (``1.0`` before any finite value, the largest float if ``M + |M|`` overflows). All diverged
    rows of a population get the same penalty; only the ranking matters to CMA-ES and DE.
    """
    if worst_finite == -math.inf:
        return 1.0
    penalty = worst_finite + max(1.0, abs(worst_finite))
    return penalty if math.isfinite(penalty) else float(torch.finfo(DTYPE).max)


def penalise(J: Tensor, worst_finite: float) -> tuple[Tensor, float]:
    """``J`` with its non-finite rows replaced by :func:`finite_penalty`, and the new largest
    finite J seen (``worst_finite`` updated with this population): what pycma and scipy get."""
    finite = torch.isfinite(J)
    if finite.any():
        worst_finite = max(worst_finite, float(J[finite].max()))
    return torch.where(finite, J, finite_penalty(worst_finite)), worst_finite


class Optimizer(ABC):
    """Ask/tell core of one run of one method.

    Subclasses set ``name`` and implement :meth:`_ask` and :meth:`_tell`; their options (and
    ``defaults``) are declared as data in :data:`~arnac_torch.optim.options.OPTIONS` under that
    name (a method registered from outside may set ``defaults`` itself; nothing else is
    accepted). ``ask()`` returns the next
    population ``[P, D]`` (inside the box); ``tell(X, J)`` gives back its objective values
    ``[P]``. A method with ``needs_gradient`` also receives ``dJ/dX`` (rows of non-finite J, and
    non-finite entries, zeroed). The best point seen is tracked here for every method.
    """

    name: ClassVar[str]
    defaults: ClassVar[dict[str, Any]]
    needs_gradient: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "defaults" not in cls.__dict__ and getattr(cls, "name", None) in OPTIONS:
            cls.defaults = defaults(cls.name)

    def __init__(self, lower, upper, *, seed: int, budget: int, **options):
        self.lower, self.upper = as_box(lower, upper)
        self.dimension = self.lower.numel()
        self.seed = check_seed(seed)
        self.budget = check_budget(budget)
        self.options = resolve_options(type(self), options)
        self._best_x: Tensor | None = None
        self._best_fun = math.inf
        self._pending: Tensor | None = None

    # --- to implement ---------------------------------------------------------------------------

    @abstractmethod
    def _ask(self) -> Tensor:
        """The next population ``[P, D]``."""

    @abstractmethod
    def _tell(self, X: Tensor, J: Tensor, grad: Tensor | None) -> None:
        """Update the search state; ``J`` is already cleaned (non-finite -> +inf)."""

    @property
    def done(self) -> bool:
        """True once the method has stopped by itself (its own termination criterion)."""
        return False

    def close(self) -> None:
        """Release resources (a worker thread); the run cannot continue afterwards."""
        self._pending = None

    # --- shared ---------------------------------------------------------------------------------

    def ask(self) -> Tensor:
        if self.done:
            raise RuntimeError(f"{self.name} has stopped; ask() after done")
        if self._pending is None:
            self._pending = self._ask()
        return self._pending

    def tell(self, X: Tensor, J: Tensor, grad: Tensor | None = None) -> None:
        if self._pending is None:
            raise RuntimeError("tell() without a pending ask()")
        if X.shape != self._pending.shape:
            raise ValueError(
                f"tell() got X of shape {list(X.shape)}, asked for {list(self._pending.shape)}"
            )
        J = clean(torch.as_tensor(J).detach().to(device=self.lower.device, dtype=DTYPE))
        if J.shape != (X.shape[0],):
            raise ValueError(f"J must have shape [{X.shape[0]}], got {list(J.shape)}")
        X = self._pending
        self._pending = None
        i = int(torch.argmin(J))  # the first minimal row
        if self._best_x is None or float(J[i]) < self._best_fun:
            self._best_x, self._best_fun = X[i].detach().clone(), float(J[i])
        self._tell(X, J, grad)

    @property
    def best(self) -> tuple[Tensor | None, float]:
        """(x [D], J) of the first-seen lowest evaluated row; ``(None, inf)`` before a tell."""
        return self._best_x, self._best_fun

    def uniform(self, rows: int, generator: torch.Generator) -> Tensor:
        """``rows`` points uniform in the box, drawn on the CPU from ``generator``."""
        return in_box(rows, self.lower, self.upper, generator)

    def dump(self, path) -> None:
        """Pickle this run's whole state to ``path`` (between a ``tell`` and the next ``ask``);
        :meth:`load` continues it bit-identically. Methods whose state holds a library object
        that does not pickle raise ``TypeError`` here (DE: its scipy solver is on a thread)."""
        with open(path, "wb") as f:
            pickle.dump(self, f)

    @staticmethod
    def load(path) -> Optimizer:
        """The optimiser :meth:`dump` wrote (pickle: load only files you wrote yourself)."""
        with open(path, "rb") as f:
            return pickle.load(f)


def check_budget(evaluations) -> int:
    try:
        value = operator.index(evaluations)
    except TypeError:
        raise TypeError(f"evaluations must be an integer, got {evaluations!r}") from None
    if isinstance(evaluations, bool) or value < 1:
        raise ValueError(f"evaluations must be an integer >= 1, got {evaluations!r}")
    return value


def resolve_options(cls: type[Optimizer], options: dict) -> dict[str, Any]:
    """Every option in effect: ``options`` over ``cls.defaults``, checked (names and values)."""
    if cls.name in OPTIONS:
        check_options(cls.name, options)
    unknown = sorted(set(options) - set(cls.defaults))
    if unknown:
        valid = ", ".join(cls.defaults) or "none"
        raise TypeError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for method {cls.name!r}; "
            f"valid options: {valid}"
        )
    return {**cls.defaults, **options}


# --- the loop ------------------------------------------------------------------------------------


def _evaluate(objective: Objective, X: Tensor, gradient: bool) -> tuple[Tensor, Tensor | None]:
    if not gradient:
        J = torch.as_tensor(objective(X))
        grad = None
    else:
        X = X.detach().requires_grad_(True)
        with torch.enable_grad():
            J = torch.as_tensor(objective(X))
            if not J.requires_grad:
                raise ValueError(
                    "method 'grad' needs a differentiable objective: J must depend on X "
                    "through autograd (got a J that does not require grad)"
                )
            finite = torch.isfinite(J.detach())
            if finite.any():
                (grad,) = torch.autograd.grad(J[finite].sum(), X, allow_unused=True)
            else:
                grad = None
        grad = torch.zeros_like(X) if grad is None else grad.detach()
        # A diverged start has no usable gradient; it must not poison Adam.
        grad = torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)
    if J.shape != (X.shape[0],):
        raise ValueError(
            f"objective returned the wrong shape: expected [B] = [{X.shape[0]}], "
            f"got {list(J.shape)}"
        )
    return clean(J.detach().to(device=X.device, dtype=DTYPE)), grad


def run_lockstep(
    objective: Objective,
    optimizers: Sequence[Optimizer],
    callbacks: Sequence[StatusCallback | None],
    start: float,
) -> list[Result]:
    """Drive ``optimizers`` (one method, one per seed) in lockstep: each round, the asks of all
    live runs are concatenated into ONE objective call and each run is told its own rows."""
    n = len(optimizers)
    gradient = optimizers[0].needs_gradient
    evaluations = [0] * n
    passes = [0] * n
    populations = [0] * n
    reasons: list[str | None] = [None] * n
    histories = [History([], [], [], []) for _ in range(n)]
    try:
        while True:
            for i, opt in enumerate(optimizers):
                if reasons[i] is None:
                    if opt.done:
                        reasons[i] = "converged"
                    elif evaluations[i] >= opt.budget:
                        reasons[i] = "budget"
            live = [i for i in range(n) if reasons[i] is None]
            if not live:
                break
            asks = [optimizers[i].ask() for i in live]
            sizes = [a.shape[0] for a in asks]
            J, grad = _evaluate(objective, torch.cat(asks), gradient)
            Js = J.split(sizes)
            grads = grad.split(sizes) if grad is not None else [None] * len(live)
            seconds = time.perf_counter() - start
            for i, X, Ji, Gi in zip(live, asks, Js, grads, strict=True):
                opt = optimizers[i]
                opt.tell(X, Ji, Gi)
                evaluations[i] += X.shape[0]
                populations[i] += 1
                passes[i] += int(gradient and bool(torch.isfinite(Ji).any()))
                best_x, best = opt.best
                h = histories[i]
                h.evaluations.append(evaluations[i])
                h.best.append(best)
                h.median.append(float(torch.median(Ji)))
                h.seconds.append(seconds)
                cb = callbacks[i]
                if cb is not None:
                    status = {
                        "method": opt.name,
                        "seed": opt.seed,
                        "population": populations[i],
                        "evaluations": evaluations[i],
                        "best_objective": best,
                        "median_objective": h.median[-1],
                        "seconds": seconds,
                        "best_x": best_x.clone(),
                    }
                    if cb(status):
                        reasons[i] = "callback"
    finally:
        for opt in optimizers:
            opt.close()
    results = []
    for i, opt in enumerate(optimizers):
        x, fun = opt.best
        results.append(
            Result(
                method=opt.name,
                seed=opt.seed,
                x=x,
                fun=fun,
                evaluations=evaluations[i],
                populations=populations[i],
                backward_passes=passes[i],
                stop_reason=reasons[i],
                history=histories[i],
                options=dict(opt.options),
            )
        )
    return results


def minimize(
    objective: Objective,
    lower,
    upper,
    *,
    method: str,
    evaluations: int,
    seed: int,
    callback: StatusCallback | None = None,
    **options,
) -> Result:
    """Minimise ``objective(X [B, D]) -> J [B]`` over the box ``[lower, upper]``.

    ``method``: a registered name (:func:`methods`); ``evaluations``: the budget in objective
    rows (rule in the module docstring); ``seed``: one integer, the whole run is a function of
    it. ``options`` are the method's (see its class' ``defaults``); an unknown one raises
    TypeError. ``callback(status)`` is called after every population with ``{"method", "seed",
    "population", "evaluations", "best_objective", "median_objective", "seconds", "best_x"}``
    (median over the rows of that population); returning a truthy value stops the run.

    >>> import torch
    >>> from arnac_torch import optim
    >>> sphere = lambda x: (x - 0.3).square().sum(-1)  # batched: [B, D] -> [B]
    >>> result = optim.minimize(sphere, [-1.0] * 3, [1.0] * 3, method="acroa", evaluations=2000,
    ...                         seed=0)
    >>> bool((result.x - 0.3).abs().max() < 0.1), result.fun < 1e-2, result.stop_reason
    (True, True, 'budget')
    """
    (result,) = minimize_many(
        objective,
        lower,
        upper,
        method=method,
        evaluations=evaluations,
        seeds=[seed],
        callbacks=[callback],
        **options,
    )
    return result


def minimize_many(
    objective: Objective,
    lower,
    upper,
    *,
    method: str,
    evaluations: int,
    seeds: Sequence[int],
    callbacks: Sequence[StatusCallback | None] | None = None,
    **options,
) -> list[Result]:
    """Independent runs of one method, one per seed, advanced in lockstep.

    Each round the populations of all live runs are concatenated into ONE objective call (what
    makes batched rollouts cheap); each run is told only its own rows and keeps its own budget.
    For an objective whose rows are independent, every run equals :func:`minimize` with that
    seed (tested for every method; DE too, its scipy solvers run on hand-off worker threads).
    ``history.seconds`` is then the shared wall time of all seeds together.
    """
    cls = get_method(method)
    seeds = [check_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    callbacks = list(callbacks) if callbacks is not None else [None] * len(seeds)
    if len(callbacks) != len(seeds):
        raise ValueError(f"got {len(seeds)} seeds but {len(callbacks)} callbacks")
    resolve_options(cls, options)  # fail on unknown options before any work
    lower, upper = as_box(lower, upper)
    budget = check_budget(evaluations)
    start = time.perf_counter()
    optimizers: list[Optimizer] = []
    try:
        for s in seeds:
            optimizers.append(cls(lower, upper, seed=s, budget=budget, **options))
    except BaseException:
        for opt in optimizers:
            opt.close()
        raise
    return run_lockstep(objective, optimizers, callbacks, start)
