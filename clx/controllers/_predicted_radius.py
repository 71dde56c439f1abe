"""The theorem's radius: the largest ``|e(0)|`` at which a law's gain conditions hold (issue 27).

The paper's semi-global statements read: for every radius there are gains that satisfy the
conditions there. Inverted, a law with given gains is covered up to the largest ``|e(0)|`` at which
``theorem_conditions`` (the one home of (kn01)/(kn02), (gradGains0)/(gradGains),
(compGains0)/(compGains)) all hold, with the bounding functions evaluated at that radius's
``|z(0)|`` bound (``ofb_z_bound``; ``OFB_BOUNDING_POLYNOMIAL``, the appendix's affine shape). The
conditions tighten as the radius grows (``rho`` increasing), so the radius is found by bisection.

- Theorems 2-3: finite, and growing with ``k``, ``K_s`` (the conditions depend on ``|z(0)|``).
- Theorem 1: its conditions (kn01)/(kn02) do not depend on the radius (the nonlinear damping
  ``k_n1 rho_2(|x|)^2`` absorbs it, and ``rho1_bar`` is the run's own): the predicted radius is
  ``inf`` when they hold and ``0`` when they do not.
"""

from __future__ import annotations

import math

from ._conditions import ofb_z_bound, theorem_conditions


def conditions_hold_at(controller, radius: float, *, lambda_min, lambda_d, stack_size, m1) -> bool:
    """Whether every gain condition of ``controller``'s theorem holds for ``|e(0)| <= radius``."""
    z = ofb_z_bound(radius, controller.alpha1) if getattr(controller, "theorem", None) in ("thm2", "thm3") else None
    conds = theorem_conditions(controller, lambda_min=lambda_min, lambda_d=lambda_d, stack_size=stack_size, m1=m1,
                               z_bound=z)
    return bool(conds) and all(c["satisfied"] for c in conds)


def predicted_radius(controller, *, lambda_min, lambda_d, stack_size, m1, r_cap: float = 1e6,
                     rel_tol: float = 1e-9) -> float:
    """The largest ``|e(0)|`` at which the conditions hold (``conditions_hold_at``): ``0`` when they
    fail at every radius (or the law has none), ``inf`` when they hold at ``r_cap``, otherwise a
    bisection to ``rel_tol``. NaN for a law that is not one of the paper's."""
    if getattr(controller, "theorem", None) is None:
        return math.nan
    consts = dict(lambda_min=lambda_min, lambda_d=lambda_d, stack_size=stack_size, m1=m1)
    if not conditions_hold_at(controller, 0.0, **consts):
        return 0.0
    if conditions_hold_at(controller, r_cap, **consts):
        return math.inf
    lo, hi = 0.0, r_cap
    while hi - lo > rel_tol * max(hi, 1e-300):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if conditions_hold_at(controller, mid, **consts) else (lo, mid)
    return lo
