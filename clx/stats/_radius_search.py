"""The radius search: the largest radius from which runs succeed at a stated confidence (no JAX).

A *probe* runs ``n`` samples at one radius and *passes* when the exact two-sided Clopper-Pearson
lower bound of its success fraction (``binomial_ci`` at ``confidence``) clears ``threshold``
(``probe_passes``: the one home of the rule). ``n`` must be able to clear it at all:
``n >= smallest_clearing_batch(threshold, confidence)`` (72 at 0.95 / 95 %).

``search_radius``: from ``start``, double the radius while probes pass (at most up to ``r_max``),
then bisect the bracket ``[last pass, first fail]`` ``bisections`` times. The result is the
bracket ``[lo, hi]`` and ``R* = lo``: a pass at ``lo`` (success certified there), a fail at ``hi``
(success not certified; a fail is not proof of failure, so ``hi`` is the first radius the runs
could not certify). A search that passes at ``r_max`` is *censored*: ``R* >= r_max``, ``hi = inf``.
A search whose first probe fails brackets ``[0, start]``. The search assumes success falls with
the radius (a ball-shaped region); every probe is returned, so a non-monotone record shows.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

from ._confidence import DEFAULT_CONFIDENCE, binomial_ci, smallest_clearing_batch


def probe_passes(k: int, n: int, threshold: float, confidence: float = DEFAULT_CONFIDENCE) -> bool:
    """Whether ``k`` successes of ``n`` certify a success probability ``>= threshold``: the
    Clopper-Pearson lower bound at ``confidence`` is at least ``threshold``."""
    return bool(n > 0 and binomial_ci(k, n, confidence)[0] >= threshold)


@dataclasses.dataclass(frozen=True)
class ProbeRecord:
    """One probe: its radius, phase (``expand`` or ``bisect``), runs, successes, interval, verdict."""

    radius: float
    phase: str
    n: int
    k: int
    ci_lo: float
    ci_hi: float
    passed: bool


@dataclasses.dataclass(frozen=True)
class RadiusResult:
    """``radius`` (``R* = lo``), the bracket ``[lo, hi]`` (``hi = inf`` when censored) and every probe."""

    radius: float
    lo: float
    hi: float
    censored: bool
    probes: tuple

    def as_dict(self) -> dict:
        return dict(radius=self.radius, lo=self.lo, hi=None if math.isinf(self.hi) else self.hi,
                    censored=self.censored, probes=[dataclasses.asdict(p) for p in self.probes])


def check_search(*, start: float, r_max: float, n: int, bisections: int, threshold: float, confidence: float) -> None:
    """Raise ``ValueError`` for a search that cannot work (before any run)."""
    if not (0 < start <= r_max and math.isfinite(r_max)):
        raise ValueError(f"need 0 < start <= r_max < inf, got start={start}, r_max={r_max}")
    if bisections < 0:
        raise ValueError(f"bisections must be >= 0, got {bisections}")
    need = smallest_clearing_batch(threshold, confidence)
    if n < need:
        raise ValueError(f"{n} runs per probe can never clear {threshold:g} at {confidence:g}: at least {need} needed "
                         "(clx.stats.smallest_clearing_batch)")


def search_radius(probe: Callable[[float, str], int], *, start: float, r_max: float, n: int, bisections: int = 4,
                  threshold: float = 0.95, confidence: float = DEFAULT_CONFIDENCE) -> RadiusResult:
    """Doubling then bisection (module docstring). ``probe(radius, phase)`` runs ``n`` samples at
    ``radius`` and returns how many succeeded."""
    check_search(start=start, r_max=r_max, n=n, bisections=bisections, threshold=threshold, confidence=confidence)
    records = []

    def run(radius: float, phase: str) -> bool:
        k = int(probe(float(radius), phase))
        if not 0 <= k <= n:
            raise ValueError(f"probe returned {k} successes of {n} runs")
        lo, hi = binomial_ci(k, n, confidence)
        passed = probe_passes(k, n, threshold, confidence)
        records.append(ProbeRecord(float(radius), phase, n, k, float(lo), float(hi), passed))
        return passed

    lo, hi, r = 0.0, math.inf, float(start)
    while True:
        if run(r, "expand"):
            lo = r
            if r >= r_max:
                break
            r = min(2.0 * r, r_max)
        else:
            hi = r
            break
    if math.isinf(hi):
        return RadiusResult(lo, lo, hi, True, tuple(records))
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if run(mid, "bisect") else (lo, mid)
    return RadiusResult(lo, lo, hi, False, tuple(records))
