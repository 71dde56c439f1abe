"""Counterexample search in a box: minimise a robustness score (negative = the claim is violated)
over ``[low, high]`` with a simulation budget, by one of three methods:

- ``gradient``: multi-start gradient descent (optax's Adam on the *smooth* score, in the box
  rescaled to the unit cube, so one learning rate fits every coordinate; each step is projected
  back into the box). The restarts are one batch: one batched call per step. A value-and-gradient
  evaluation of one candidate counts as one simulation (its cost is a few simulations' worth: the
  wall time is reported beside the count).
- ``cmaes``: CMA-ES (the ``cmaes`` package: ask/tell, box bounds; each generation is one batch).
- ``random``: uniform draws in the box (what Monte Carlo sampling does), in batches.

Every method judges each candidate by the *exact* score and keeps the best one; the history is
the best exact score against the simulations used. A search stops at its budget, or at its first
counterexample when ``stop_at_counterexample``.

The score is a callable on a batch of points in the box (numpy in, numpy out), so the same search
runs on a config's closed loop (``clx.experiments.falsify``) or on any other model.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

METHODS = ("gradient", "cmaes", "random")


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """The box searched: one name per coordinate (``q0[0]``, ``theta[3]``, ``gain.kp``), its bounds."""

    names: tuple
    low: np.ndarray
    high: np.ndarray

    def __post_init__(self):
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        if low.ndim != 1 or low.shape != high.shape or len(self.names) != low.shape[0]:
            raise ValueError(f"a search space needs one name, low and high per coordinate, got {len(self.names)} "
                             f"names, low {low.shape}, high {high.shape}")
        if low.shape[0] == 0:
            raise ValueError("the search space is empty: the config samples no input within a box")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low <= high)):
            raise ValueError(f"a search box needs finite low <= high, got low {low.tolist()}, high {high.tolist()}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def dim(self) -> int:
        return self.low.shape[0]

    def point(self, u: np.ndarray) -> np.ndarray:
        """The point of unit-cube coordinates ``u`` (clipped into the cube first: the projection)."""
        return self.low + np.clip(u, 0.0, 1.0) * (self.high - self.low)

    def unit(self, x: np.ndarray) -> np.ndarray:
        width = np.where(self.high > self.low, self.high - self.low, 1.0)
        return np.clip((np.asarray(x, float) - self.low) / width, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class Scores:
    """What a search may call: ``exact(X) -> (B,)``; ``smooth_grad(X) -> (smooth (B,), grad (B, d),
    exact (B,))`` for the gradient method (``None``: that method is unavailable)."""

    exact: Callable
    smooth_grad: Callable | None = None


@dataclasses.dataclass
class SearchResult:
    method: str
    best_x: np.ndarray
    best_score: float
    simulations: int
    first_counterexample: int | None  # simulations used when the first negative exact score was seen
    history_simulations: np.ndarray  # after each batch
    history_best: np.ndarray  # best exact score so far, after each batch
    wall_s: float

    def simulations_to(self, margin: float) -> int | None:
        """Simulations the search needed for its best exact score to reach ``margin`` or below."""
        hit = np.nonzero(self.history_best <= margin)[0]
        return None if hit.size == 0 else int(self.history_simulations[hit[0]])

    def to_dict(self) -> dict:
        return dict(method=self.method, best_x=self.best_x.tolist(), best_score=float(self.best_score),
                    simulations=int(self.simulations), first_counterexample=self.first_counterexample,
                    wall_s=float(self.wall_s))


class _Tracker:
    def __init__(self, method, budget, stop):
        self.method, self.budget, self.stop = method, int(budget), stop
        self.sims, self.best, self.best_x, self.first = 0, np.inf, None, None
        self.hist_s, self.hist_b = [], []
        self.t0 = time.perf_counter()

    def left(self) -> int:
        return self.budget - self.sims

    def done(self) -> bool:
        return self.left() <= 0 or (self.stop and self.first is not None)

    def add(self, X, exact) -> None:
        exact = np.where(np.isnan(exact), np.inf, np.asarray(exact, float))  # NaN: no verdict, never a counterexample
        for k in range(len(exact)):  # in order: the count at the first counterexample is exact
            self.sims += 1
            if exact[k] < self.best or self.best_x is None:
                self.best, self.best_x = float(exact[k]), np.array(X[k], float)
            if self.first is None and exact[k] < 0:
                self.first = self.sims
        self.hist_s.append(self.sims)
        self.hist_b.append(self.best)

    def result(self) -> SearchResult:
        return SearchResult(self.method, self.best_x, self.best, self.sims, self.first, np.asarray(self.hist_s, np.int64),
                            np.asarray(self.hist_b, float), time.perf_counter() - self.t0)


def random_search(space: SearchSpace, scores: Scores, budget: int, *, seed: int = 0, batch: int = 64,
                  stop_at_counterexample: bool = False) -> SearchResult:
    """Uniform draws in the box, ``batch`` per call, up to ``budget`` simulations."""
    rng = np.random.default_rng(seed)
    track = _Tracker("random", budget, stop_at_counterexample)
    while not track.done():
        X = space.point(rng.uniform(size=(min(batch, track.left()), space.dim)))
        track.add(X, scores.exact(X))
    return track.result()


def cmaes_search(space: SearchSpace, scores: Scores, budget: int, *, seed: int = 0, population: int | None = None,
                 sigma: float = 0.3, stop_at_counterexample: bool = True, start=None) -> SearchResult:
    """CMA-ES in the unit cube (bounds ``[0, 1]`` per coordinate), started at the box's centre (or
    ``start``), step ``sigma`` (a fraction of the box); one generation per batched call."""
    import cmaes

    d = space.dim
    mean = np.full(d, 0.5) if start is None else space.unit(start)
    optimizer = cmaes.CMA(mean=mean, sigma=sigma, bounds=np.tile([0.0, 1.0], (d, 1)), seed=seed,
                          population_size=population)
    track = _Tracker("cmaes", budget, stop_at_counterexample)
    while not track.done():
        size = min(optimizer.population_size, track.left())
        U = np.stack([optimizer.ask() for _ in range(optimizer.population_size)])
        X = space.point(U)
        exact = np.asarray(scores.exact(X[:size]), float)
        track.add(X[:size], exact)
        if size < optimizer.population_size:
            break  # the budget ends inside a generation: no tell with a partial population
        # CMA-ES ranks: a NaN (no verdict) ranks last, -inf (a diverged run) first
        optimizer.tell(list(zip(U, np.nan_to_num(exact, nan=np.inf, posinf=1e300, neginf=-1e300))))
    return track.result()


def gradient_search(space: SearchSpace, scores: Scores, budget: int, *, seed: int = 0, restarts: int = 8,
                    learning_rate: float = 0.05, starts=None, stop_at_counterexample: bool = True) -> SearchResult:
    """Adam on the smooth score from ``restarts`` starts (uniform in the box, or the rows of
    ``starts``, e.g. a Monte Carlo's worst runs), all restarts one batch, projected into the box
    after every step, up to ``budget`` simulations (a value-and-gradient counts as one)."""
    import optax

    if scores.smooth_grad is None:
        raise ValueError("the gradient method needs a differentiable score (Scores.smooth_grad)")
    rng = np.random.default_rng(seed)
    if starts is None:
        U = rng.uniform(size=(restarts, space.dim))
    else:
        U = space.unit(np.atleast_2d(np.asarray(starts, float)))
    width = space.high - space.low
    optimizer = optax.adam(learning_rate)
    state = optimizer.init(U)
    track = _Tracker("gradient", budget, stop_at_counterexample)
    while not track.done():
        X = space.point(U[: track.left()])  # fewer than the restarts only at the budget's last step
        _, grad_x, exact = scores.smooth_grad(X)
        track.add(X, exact)
        if track.done():
            break
        grad_u = np.nan_to_num(np.asarray(grad_x, float) * width, nan=0.0, posinf=0.0, neginf=0.0)
        updates, state = optimizer.update(grad_u, state, U)
        U = np.clip(np.asarray(optax.apply_updates(U, updates)), 0.0, 1.0)
    return track.result()


def search(method: str, space: SearchSpace, scores: Scores, budget: int, *, seed: int = 0, **options) -> SearchResult:
    """One search by ``method`` (``METHODS``); ``options`` go to its function."""
    if method not in METHODS:
        raise ValueError(f"unknown search method {method!r}; allowed: {', '.join(METHODS)}")
    if not int(budget) >= 1:
        raise ValueError(f"the simulation budget must be a positive integer, got {budget}")
    fn = dict(gradient=gradient_search, cmaes=cmaes_search, random=random_search)[method]
    return fn(space, scores, int(budget), seed=seed, **options)
