"""Per-run measurements of SPEC section 5: final errors, fitted exponential rates and the
largest rate certified by the theorem's bound ``|y(t)| <= kappa |y(0)| exp(-c t)``.

All functions are jax-traceable on one run's saved series, so a batch is a ``jax.vmap``.
The second half measures SPEC section 7's corrected claims, about the CL fixed point ``theta*``.
"""

import jax
import jax.numpy as jnp

from .. import _linalg as linalg
from ._closed_loop import desired
from ..controllers._controller import AbstractController
from .._misc import spectral_norm
from ..systems._system import AbstractSystem, inertia_bounds
from .._types import Array, Float, Scalar

# Below this absolute level a norm is numerical noise: such points are left out of rate fits.
NOISE_FLOOR = 1e-13


def fitted_rate(ts: Float[Array, " T"], x: Float[Array, " T"], floor: float = NOISE_FLOOR) -> Scalar:
    """Least-squares decay rate ``c`` of ``log |x(t)| ~ a - c t`` over the points where ``x`` is
    finite and above ``floor``. Positive = decaying. NaN when fewer than 3 points qualify."""
    valid = jnp.isfinite(x) & (x > floor)
    w = valid.astype(ts.dtype)
    count = jnp.sum(w)
    logx = jnp.log(jnp.where(valid, x, 1.0))
    t_mean = jnp.sum(w * ts) / jnp.maximum(count, 1)
    l_mean = jnp.sum(w * logx) / jnp.maximum(count, 1)
    cov = jnp.sum(w * (ts - t_mean) * (logx - l_mean))
    var = jnp.sum(w * (ts - t_mean) ** 2)
    slope = cov / jnp.where(var > 0, var, 1.0)
    return jnp.where((count >= 3) & (var > 0), -slope, jnp.nan)


def _certified_rate(ts, y, kappa, i0, t0) -> Scalar:
    """``min_{t > t0} (log(kappa y[i0]) - log y(t)) / (t - t0)`` over the saved points from ``i0``."""
    index = jnp.arange(ts.shape[0])
    from_start = index >= i0
    y0 = y[i0]
    later = from_start & (ts > t0)
    bound = jnp.log(kappa * y0)
    logy = jnp.log(jnp.where(y > 0, y, 1.0))
    candidates = jnp.where(later & (y > 0), (bound - logy) / jnp.where(later, ts - t0, 1.0), jnp.inf)
    c = jnp.min(candidates)
    ok = jnp.all(jnp.isfinite(y) | ~from_start) & (y0 > 0)
    return jnp.where(ok, c, jnp.nan)


def certified_rate(ts: Float[Array, " T"], y: Float[Array, " T"], kappa) -> Scalar:
    """Largest ``c`` with ``y(t) <= kappa y(0) exp(-c t)`` at every saved ``t > 0``:
    ``min_t (log(kappa y(0)) - log y(t)) / t``. Negative when the bound fails for every ``c >= 0``
    (the overshoot exceeds ``kappa``); NaN when the run has non-finite values."""
    return _certified_rate(ts, y, kappa, 0, 0.0)


def certified_rate_after(ts: Float[Array, " T"], y: Float[Array, " T"], kappa, t_start) -> Scalar:
    """``certified_rate`` of the bound restarted at the first saved time ``t0 >= t_start``:
    the largest ``c`` with ``y(t) <= kappa y(t0) exp(-c (t - t0))`` for every saved ``t > t0``.
    NaN when no saved time reaches ``t_start`` or the series is non-finite from ``t0`` on."""
    reached = ts >= t_start
    i0 = jnp.argmax(reached)
    c = _certified_rate(ts, y, kappa, i0, ts[i0])
    return jnp.where(jnp.any(reached), c, jnp.nan)


def run_metrics(ts, e_norm, theta_tilde_norm, y_norm, kappa, status) -> dict[str, Scalar]:
    """The per-sample scalar columns: ``e_final, theta_tilde_final, rate_e, rate_theta, rate_y,
    certified_rate``. A failed run (``status != 0``) has NaN final values and rates over the part
    it completed; its certified rate is NaN."""
    failed = status != 0
    nan = jnp.nan
    return dict(
        e_final=jnp.where(failed, nan, e_norm[-1]),
        theta_tilde_final=jnp.where(failed, nan, theta_tilde_norm[-1]),
        rate_e=fitted_rate(ts, e_norm),
        rate_theta=fitted_rate(ts, theta_tilde_norm),
        rate_y=fitted_rate(ts, y_norm),
        certified_rate=jnp.where(failed, nan, certified_rate(ts, y_norm, kappa)),
    )


def theorem_constant(system: AbstractSystem, controller: AbstractController, num: int = 66049) -> float:
    """``kappa = sqrt(lambda2 / lambda1)`` of the controller's theorem, with Property 1's ``m1, m2``
    computed for the system over its joint range (needs concrete values)."""
    m1, m2 = inertia_bounds(system, num=num)
    return float(controller.kappa(m1, m2, system.n, system.p))


def stack_fixed_point(stack_Y, stack_U, stack_recorded) -> Float[Array, " p"]:
    """The estimate the CL term alone drives to: ``A^{-1} b`` with ``A = sum Y_i^T Y_i`` and
    ``b = sum Y_i^T U_i`` over the active window's recorded entries.

    Since ``U_i = Y_df,i theta + Omega_i``, this is ``theta + A^{-1} sum Y_i^T Omega_i``: the floor
    that ``theta_tilde`` settles at once the tracking error (and so the gradient term) has died out,
    set by the tracking errors at the recording instants (SPEC section 5's open question).
    NaN when the recorded entries do not identify theta (``A`` singular)."""
    from ..stacks._stack import CLTerm, StackMemory

    memory = StackMemory(Y=stack_Y, U=stack_U, rho=jnp.zeros(stack_recorded.shape, stack_U.dtype), recorded=stack_recorded)
    cl = CLTerm.from_memory(memory)
    eig = linalg.eigvalsh(cl.A)
    well_posed = eig[0] > 1e-12 * jnp.maximum(eig[-1], 1e-300)
    x = linalg.solve(jnp.where(well_posed, cl.A, jnp.eye(cl.A.shape[0])), cl.b)
    return jnp.where(well_posed, x, jnp.nan)


def stack_floor(stack_Y, stack_U, stack_recorded, theta) -> Scalar:
    """``|theta - A^{-1} b|``: the parameter-error floor predicted from the recorded stack."""
    return jnp.linalg.norm(theta - stack_fixed_point(stack_Y, stack_U, stack_recorded))


# --- The corrected claims (SPEC section 7): convergence to the CL fixed point theta* ---------


def _active_entries(stack_Y, stack_U, stack_recorded):
    """The active window's ``Y_i`` (N, n, p), ``U_i`` (N, n) and recorded mask (N,)."""
    from ..stacks._stack import StackMemory

    memory = StackMemory(Y=stack_Y, U=stack_U, rho=jnp.zeros(stack_recorded.shape, stack_U.dtype), recorded=stack_recorded)
    a = memory.active_window()
    return stack_Y[a], stack_U[a], stack_recorded[a]


def stack_residuals(stack_Y, stack_U, theta) -> Float[Array, "W N n"]:
    """``Omega_i = U_i - Y_i theta``: what the recorded filtered torque holds beyond the
    desired-state model, at each recording instant (entries not recorded are meaningless)."""
    return stack_U - jnp.einsum("wnij,j->wni", stack_Y, theta)


def ultimate_bound(stack_Y, stack_U, stack_recorded, theta) -> Scalar:
    """SPEC section 7, claim 2: ``||A^{-1}|| sum_i |Y_i| |Omega_i|`` (2-norms; ``||A^{-1}|| =
    1 / lambda_min(A)``) over the active window's recorded entries, a bound on
    ``|theta - theta*| = |A^{-1} sum_i Y_i^T Omega_i|``. NaN when ``A`` is singular."""
    Y, U, mask = _active_entries(stack_Y, stack_U, stack_recorded)
    w = mask.astype(Y.dtype)
    A = jnp.einsum("i,inp,inq->pq", w, Y, Y)
    eig = linalg.eigvalsh(A)
    well_posed = eig[0] > 1e-12 * jnp.maximum(eig[-1], 1e-300)
    omega = jnp.linalg.norm(U - jnp.einsum("inp,p->in", Y, theta), axis=-1)
    total = jnp.sum(w * spectral_norm(Y) * omega)
    return jnp.where(well_posed, total / jnp.where(well_posed, eig[0], 1.0), jnp.nan)


def error_norm_about(controller, system, trajectory, ts, states, theta_ref) -> Float[Array, " T"]:
    """``|y(t)|`` of the controller's theorem with ``theta_tilde`` replaced by ``theta_ref -
    theta_hat`` (e.g. ``theta_ref = theta*``), from the saved ODE states (``simulate(...,
    save_state=True)``, ``Solution.state``): the theorem's error vector about ``theta_ref``."""
    def one(t, s):
        des = desired(system, trajectory, t, False)
        return jnp.linalg.norm(controller.error_vector(s.ctrl, s.q, s.dq, des, theta_ref))

    return jax.vmap(one)(ts, states)


def shifted_error_norm(y_norm, theta_tilde, theta_hat, theta_ref) -> Float[Array, " T"]:
    """The same norm from the saved ``y_norm`` and ``theta_tilde`` alone (no saved state):
    ``sqrt(|y|^2 - |theta_tilde|^2 + |theta_hat - theta_ref|^2)``. The subtraction loses the
    non-parameter part below about ``1e-8 |theta_tilde|``; prefer ``error_norm_about``."""
    rest = jnp.maximum(y_norm**2 - jnp.sum(theta_tilde**2, axis=-1), 0.0)
    return jnp.sqrt(rest + jnp.sum((theta_hat - theta_ref) ** 2, axis=-1))


def corrected_claim_metrics(
    ts, theta_hat, y_star_norm, stack_Y, stack_U, stack_recorded, theta, kappa, t_complete, status
) -> dict[str, Scalar]:
    """The per-sample columns of SPEC section 7's corrected claims, about ``theta* = A^{-1} b``
    (``stack_fixed_point``) of the active window:

    - ``theta_star_error_final``: ``|theta_hat(t1) - theta*|``;
    - ``rate_theta_star``: decay rate fitted on ``|theta_hat(t) - theta*|`` over ``t >= t_complete``
      (the stack complete: claim 1 needs it);
    - ``certified_rate_star``: the theorem's bound (``kappa``) for ``y_star_norm`` (the error vector
      about ``theta*``: ``error_norm_about`` or ``shifted_error_norm``), restarted at
      ``t_complete`` (``certified_rate_after``); ``> 0``: the bound holds with some ``c > 0``;
    - ``theta_star_floor``: ``|theta - theta*|``; ``ultimate_bound``: ``||A^{-1}|| sum |Y_i||Omega_i|``;
      ``floor_final``: ``|theta - theta_hat(t1)|``; ``ultimate_bound_holds``: both ``|theta - theta*|``
      and ``|theta - theta_hat(t1)|`` are ``<= ultimate_bound`` (claim 2, with ``1e-9`` relative slack).

    A failed run (``status != 0``) or a singular ``A`` gives NaN (and ``ultimate_bound_holds``
    False). ``theta`` is the plant's (nominal) parameter vector; ``t_complete`` the instant the
    active window was completed (a fixed stack: ``stack.times[-1]``)."""
    failed = status != 0
    nan = jnp.nan
    theta_star = stack_fixed_point(stack_Y, stack_U, stack_recorded)
    dist = jnp.linalg.norm(theta_hat - theta_star, axis=-1)
    bound = ultimate_bound(stack_Y, stack_U, stack_recorded, theta)
    floor_star = jnp.linalg.norm(theta - theta_star)
    floor_final = jnp.linalg.norm(theta - theta_hat[-1])
    slack = 1.0 + 1e-9
    holds = (floor_star <= bound * slack) & (floor_final <= bound * slack) & ~failed
    after = ts >= t_complete
    return dict(
        theta_star_error_final=jnp.where(failed, nan, dist[-1]),
        rate_theta_star=fitted_rate(ts, jnp.where(after, dist, nan)),
        certified_rate_star=jnp.where(failed, nan, certified_rate_after(ts, y_star_norm, kappa, t_complete)),
        theta_star_floor=floor_star,
        ultimate_bound=bound,
        floor_final=jnp.where(failed, nan, floor_final),
        ultimate_bound_holds=holds,
    )


# How close to theta* counts as "at theta*": the adaptive solver holds theta_hat to about
# rtol |theta| + atol per step, so |theta_hat - theta*| plateaus near that level once it gets there
# (phase-1 measurement: ~1e-5 at rtol 1e-6). A factor of 100 above it is "reached theta*".
STAR_TOL_FACTOR = 100.0


def theta_star_tolerance(theta, rtol, atol) -> Scalar:
    """``STAR_TOL_FACTOR (rtol |theta| + atol)``: the distance from ``theta*`` counted as reached."""
    return STAR_TOL_FACTOR * (rtol * jnp.linalg.norm(theta) + atol)


def theta_star_reach(ts: Float[Array, " T"], dist: Float[Array, " T"], t_complete, tol) -> dict[str, Scalar]:
    """When ``dist = |theta_hat - theta*|`` first gets within ``tol`` after ``t_complete``, and the
    mean exponential rate until then:

    - ``t_reach_star``: the first saved ``t >= t_complete`` with ``dist(t) <= tol`` (NaN if never);
    - ``rate_reach_star``: ``log(dist(t_c) / dist(t_reach)) / (t_reach - t_c)``, ``t_c`` the first
      saved time ``>= t_complete`` (NaN when not reached or already within ``tol`` at ``t_c``).

    Unlike a fit over all of ``t >= t_complete`` it is not flattened by the plateau at the solver
    tolerance that follows."""
    after = ts >= t_complete
    below = after & jnp.isfinite(dist) & (dist <= tol)
    reached = jnp.any(below)
    i_r = jnp.argmax(below)
    i_c = jnp.argmax(after)
    t_r, t_c = ts[i_r], ts[i_c]
    span = t_r - t_c
    ok = reached & jnp.any(after) & (span > 0) & (dist[i_r] > 0) & jnp.isfinite(dist[i_c])
    rate = jnp.log(jnp.where(ok, dist[i_c] / jnp.where(ok, dist[i_r], 1.0), 1.0)) / jnp.where(ok, span, 1.0)
    return dict(t_reach_star=jnp.where(reached, t_r, jnp.nan), rate_reach_star=jnp.where(ok, rate, jnp.nan))


def stack_completion_time(stack_times, stack_recorded, refresh_period) -> Scalar:
    """The instant the active window (``StackMemory.active_window``) was completed: its last
    recording instant, ``times[-1] + a * period`` for window ``a`` of a refreshed stack."""
    complete = jnp.sum(jnp.all(stack_recorded, axis=1))
    a = jnp.maximum(complete - 1, 0)
    return stack_times[-1] + (0.0 if refresh_period is None else a * refresh_period)
