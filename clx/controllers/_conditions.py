"""The one home of the paper's gain conditions, and the run-time facts a results folder records.

For exp-runner (the store/runner half): call ``clx.controllers._conditions.run_facts(system, controller,
trajectory, stack, t1, q0=..., m1=...)`` once per grid point (``controller`` built with that grid
point's gains; ``q0`` the grid point's sampled initial positions, shape (S, n), i.e. the
``q0_*`` columns of its rows; ``m1`` the sampled plants' ``m1`` column of its rows) and store
``manifest["facts"] = [{"grid_index": i, **facts}, ...]``. ``FACTS_VERSION`` is recorded in every
facts dict; the report refuses a folder without facts (``clx.report._inputs``).

Conditions (SPEC section 4, the paper's equations):

- (kn01) ``k_n1 >> 1/(4 min(alpha lambda_min(K_p), lambda_min(K_r)))``
- (kn02) ``k_n2 >> 1/(4 k_theta lambda_)``, ``lambda_ = lambda_min(sum Y_i^T Y_i)``
- (kn03) ``k_n3 >> 1/(4 min(alpha1, alpha2, alpha3))``
- (kn04) ``k_n4 >> 1/2``
- (gradGains0)/(gradGains): ``k = (alpha2 + k_n2 (k_theta rho3_bar N lambda_d)^2 + k_n3 rho4^2)/(m1 alpha2)``,
  ``lambda_min(K_s) >= 1 + k_n2 (k_theta rho3_bar N lambda_d)^2``
- (compGains0)/(compGains): the same plus ``k_n4 rho3^2`` in both.

The facts evaluate the weakest reading of each condition: the strict inequalities without the
paper's ``>>``; for the output-feedback laws the damping gains ``k_n2, k_n3, k_n4`` (design
numbers, not gains of the law) sit at their bare lower bounds and the bounding functions are
``rho3 = rho4 = 1 + |z|`` (``OFB_BOUNDING_POLYNOMIAL``) at the sampled ``|z(0)|`` bound
(``e_f(0) = 0``, ``|eta(0)| <= max(alpha1) |e(0)|``).

The bounding functions ``rho_3``, ``rho_4`` are functions of ``|z|``; a gain computed from them
is fixed before the run, so they enter as numbers: either the value at the radius of interest,
or polynomial coefficients ``(c0, c1, ...)`` with ``z_bound`` (then ``rho(z_bound)`` is used).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..stacks._stack import Stack, filtered_desired_regressor, lambda_min as stack_information_lambda_min
from ..systems._system import inertia_bounds

FACTS_VERSION = 1
OFB_BOUNDING_POLYNOMIAL = (1.0, 1.0)  # rho3 = rho4 = 1 + |z| (the appendix's affine shape)
KN04_LOWER_BOUND = 0.5


def polynomial_at(rho, z_bound) -> float:
    """A bounding function given as a number (its value) or polynomial coefficients ``(c0, c1, ...)``
    evaluated at ``z_bound``."""
    rho = np.atleast_1d(np.asarray(rho, float))
    if rho.size == 1:
        return float(rho[0])
    if z_bound is None:
        raise ValueError("polynomial bounding coefficients need z_bound (the |z| radius they are evaluated at)")
    return float(np.polyval(rho[::-1], z_bound))


@dataclasses.dataclass(frozen=True)
class StackConstants:
    """Stack quantities the gain conditions use: ``N``, ``lambda_d = max |Y_i|``, ``lambda_min``."""

    size: int
    lambda_d: float
    lambda_min: float

    @staticmethod
    def of(system, trajectory, stack: Stack, beta) -> "StackConstants":
        Y = filtered_desired_regressor(system, trajectory, beta, stack.times)
        return StackConstants(
            size=stack.size,
            lambda_d=float(jnp.max(jnp.linalg.norm(Y, ord=2, axis=(1, 2)))),
            lambda_min=float(stack_information_lambda_min(Y)),
        )


# ---- the bounds, one function each ---------------------------------------------------------


def kn01_lower_bound(*, alpha, kp, kr) -> float:
    """(kn01): ``1/(4 min(alpha lambda_min(K_p), lambda_min(K_r)))`` (diagonal gains: their minima)."""
    return 1.0 / (4 * min(_min(alpha) * _min(kp), _min(kr)))


def kn02_lower_bound(*, k_theta, lambda_min) -> float:
    """(kn02): ``1/(4 k_theta lambda_)``; ``inf`` when ``k_theta`` or ``lambda_`` is not positive."""
    k_theta, lambda_min = float(k_theta), float(lambda_min)
    return 1.0 / (4 * k_theta * lambda_min) if (k_theta > 0 and lambda_min > 0) else math.inf


def thm1_gamma(*, alpha, kp, kr, kn1, k_theta, kn2, stack_lambda_min):
    """Theorem 1's ``gamma`` of ``V' <= -gamma |y|^2``: ``min(min(alpha lambda_min(K_p),
    lambda_min(K_r)) - 1/(4 k_n1), k_theta lambda_ - 1/(4 k_n2))`` (the proof's completed squares;
    ``-inf`` with ``k_n1 = 0`` or ``k_n2 = 0``). Traceable; diagonal gains enter by their minima."""
    tracking = jnp.minimum(jnp.min(alpha) * jnp.min(kp), jnp.min(kr)) - 1.0 / (4.0 * kn1)
    learning = k_theta * stack_lambda_min - 1.0 / (4.0 * kn2)
    return jnp.minimum(tracking, learning)


def kn03_lower_bound(alphas) -> float:
    """(kn03): ``1/(4 min(alpha1, alpha2, alpha3))``."""
    return 1.0 / (4 * min(_min(a) for a in alphas))


def damping_lower_bounds(*, k_theta, lambda_min, alphas) -> dict[str, float]:
    """Strict lower bounds of (kn02), (kn03), (kn04): ``kn2 > 1/(4 k_theta lambda_)``,
    ``kn3 > 1/(4 min(alpha1, alpha2, alpha3))``, ``kn4 > 1/2``. The paper asks for ``>>``."""
    if not (k_theta > 0 and lambda_min > 0):
        raise ValueError(f"k_theta and the stack's lambda_min must be positive, got {k_theta}, {lambda_min}")
    return dict(kn2=kn02_lower_bound(k_theta=k_theta, lambda_min=lambda_min), kn3=kn03_lower_bound(alphas),
                kn4=KN04_LOWER_BOUND)


def ofb_gains(*, m1, alpha2, k_theta, stack_size, lambda_d, rho3_bar, rho4, kn2, kn3, kn4=None, rho3=None,
              z_bound=None) -> tuple[float, float]:
    """``(k, lambda_min(K_s))`` from (gradGains0)/(gradGains) (``kn4 is None``: Theorem 2) or
    (compGains0)/(compGains) (Theorem 3, with ``kn4`` and ``rho3``). ``K_s`` is returned at its
    lower bound (the condition is an inequality)."""
    r3bar, r4 = polynomial_at(rho3_bar, z_bound), polynomial_at(rho4, z_bound)
    cl = kn2 * (k_theta * r3bar * stack_size * lambda_d) ** 2
    extra = 0.0
    if kn4 is not None:
        if rho3 is None:
            raise ValueError("Theorem 3's conditions need rho3 as well as kn4")
        extra = kn4 * polynomial_at(rho3, z_bound) ** 2
    k = (alpha2 + cl + kn3 * r4**2 + extra) / (m1 * alpha2)
    ks = 1.0 + cl + extra
    return float(k), float(ks)


# ---- the conditions of one batch -------------------------------------------------------------


def _min(x) -> float:
    return float(np.min(np.asarray(x, float)))


def _condition(name: str, gain: str, value: float, bound: float, strict: bool) -> dict:
    value, bound = float(value), float(bound)
    ok = (value > bound) if strict else (value >= bound)
    return dict(name=name, gain=gain, value=value, bound=bound if math.isfinite(bound) else None,
                relation=">" if strict else ">=", satisfied=bool(ok and math.isfinite(bound)))


def theorem_conditions(controller, *, lambda_min, lambda_d, stack_size, m1, z_bound) -> list[dict]:
    """The gain conditions of ``controller``'s theorem, each ``{name, gain, value, bound, relation,
    satisfied}`` (``gain``: the law's gain it constrains; ``bound`` ``None`` when no finite value
    satisfies it; empty for a law that is not one of the paper's). ``z_bound``: the ``|z(0)|``
    bound the output-feedback conditions are evaluated at."""
    theorem = getattr(controller, "theorem", None)
    if theorem is None:
        return []
    k_theta = _min(controller.k_theta)
    kn2_low = kn02_lower_bound(k_theta=k_theta, lambda_min=lambda_min)
    if theorem == "thm1":
        kn1_low = kn01_lower_bound(alpha=controller.alpha, kp=controller.kp, kr=controller.kr)
        return [_condition("kn01", "kn1", _min(controller.kn1), kn1_low, strict=True),
                _condition("kn02", "kn2", _min(controller.kn2), kn2_low, strict=True)]
    composite = theorem == "thm3"
    alphas = (controller.alpha1, controller.alpha2, controller.alpha3)
    if math.isfinite(kn2_low) and z_bound is not None and math.isfinite(z_bound) and m1 > 0:
        rho = OFB_BOUNDING_POLYNOMIAL
        k_need, ks_need = ofb_gains(
            m1=m1, alpha2=_min(controller.alpha2), k_theta=k_theta, stack_size=stack_size, lambda_d=lambda_d,
            rho3_bar=rho, rho4=rho, kn2=kn2_low, kn3=kn03_lower_bound(alphas),
            kn4=KN04_LOWER_BOUND if composite else None, rho3=rho if composite else None, z_bound=z_bound)
    else:  # (kn02) cannot hold, or no |z(0)| bound: no finite requirement
        k_need = ks_need = math.inf
    names = ("compGains0", "compGains") if composite else ("gradGains0", "gradGains")
    return [_condition(names[0], "k", _min(controller.k), k_need, strict=False),
            _condition(names[1], "ks", _min(controller.ks), ks_need, strict=False)]


def ofb_z_bound(e0_max: float, alpha1) -> float:
    """``|z(0)|`` bound of the output-feedback laws, ``z = (e, e_f, eta)``: ``e_f(0) = 0`` and
    ``|eta(0)| <= max(alpha1) |e(0)|`` (the surrogate starts with ``w(0) = k e(0)``)."""
    return float(e0_max) * math.sqrt(1 + float(np.max(np.asarray(alpha1, float))) ** 2)


def recorded_stack_times(stack: Stack, t1: float) -> np.ndarray:
    """Every instant the run records (all windows of a refreshed stack), those ``<= t1``."""
    times = np.asarray(stack.window_times(stack.num_windows(t1)), float).reshape(-1)
    return times[times <= t1]


def _jsonable(x):
    a = np.asarray(x)
    return a.item() if a.ndim == 0 else a.tolist()


def run_facts(system, controller, trajectory, stack: Stack, t1: float, *, q0=None, m1=None, m2=None) -> dict:
    """What a report needs to know about one grid point, computed once at run time
    (JSON-serialisable). ``q0``: the grid point's sampled initial positions (S, n), for ``e0_max``
    and the output-feedback ``|z(0)|`` bound; ``m1``, ``m2``: the sampled plants' ``m1``/``m2``
    values (their min/max are kept; default: Property 1's bounds of ``system``). Keys: ``facts_version, n, p, theorem, controller, gains,
    stack_size, stack_times, refresh_period, lambda_d, lambda_min, qd0, e0_max, z_bound, m1, m2,
    conditions, conditions_satisfied``."""
    t1 = float(t1)
    consts = StackConstants.of(system, trajectory, stack, controller.filter_gain())
    if m1 is None or m2 is None:
        m1_sys, m2_sys = inertia_bounds(system)
        m1 = m1_sys if m1 is None else m1
        m2 = m2_sys if m2 is None else m2
    m1, m2 = float(np.nanmin(np.asarray(m1, float))), float(np.nanmax(np.asarray(m2, float)))
    qd0 = np.asarray(trajectory.position(0.0), float)
    if q0 is not None and np.size(q0):
        e0_max = float(np.nanmax(np.linalg.norm(qd0 - np.asarray(q0, float).reshape(-1, system.n), axis=1)))
    else:
        e0_max = None
    theorem = getattr(controller, "theorem", None)
    z_bound = ofb_z_bound(e0_max, controller.alpha1) if (theorem in ("thm2", "thm3") and e0_max is not None) else None
    conditions = theorem_conditions(controller, lambda_min=consts.lambda_min, lambda_d=consts.lambda_d,
                                    stack_size=consts.size, m1=m1, z_bound=z_bound)
    gains = {f.name: _jsonable(getattr(controller, f.name)) for f in dataclasses.fields(controller)
             if isinstance(getattr(controller, f.name), (jnp.ndarray, np.ndarray, float, int))}
    return dict(
        facts_version=FACTS_VERSION,
        n=int(system.n),
        p=int(system.p),
        theorem=theorem,
        controller=type(controller).__name__,
        gains=gains,
        stack_size=int(consts.size),
        stack_times=recorded_stack_times(stack, t1).tolist(),
        refresh_period=None if stack.refresh is None else float(stack.refresh.period),
        lambda_d=consts.lambda_d,
        lambda_min=consts.lambda_min,
        qd0=qd0.tolist(),
        e0_max=e0_max,
        z_bound=z_bound,
        m1=float(m1),
        m2=m2,
        conditions=conditions,
        conditions_satisfied=(all(c["satisfied"] for c in conditions) if conditions else None),
    )
