"""The paper's hypotheses checked along the runs, and the a-priori floor bound that can fail.

- The lemma ``|Omega(t)| <= rho(s) w`` (FSFB: ``rho1(|x|) |r|``; output feedback:
  ``rho3(|z|) |z|``), where ``Omega = tau_f - Y_df theta`` is what the torque filter holds beyond
  the desired-state model, is evaluated at every saved time with the law's own bounding function
  and with the appendix's, derived from the plant's constants (``residual_lemma`` of the law).
  Its *margin* is ``max_t |Omega| / (rho(s) w)``: above 1 the lemma is violated along the run.
- The a-priori floor bound of SPEC section 7 (claim 2) bounds ``|theta* - theta|`` by what the
  proof uses, the tracking errors at the recording instants:
  ``(1 / lambda_min(A)) sum_i |Y_i| rho(s_i) w_i``. It never reads ``U_i``, so it can fail: it
  fails exactly where the lemma fails at the recording instants badly enough.

Traceable on one run; a batch is a ``jax.vmap``.
"""

import jax
import jax.numpy as jnp

from .. import _linalg as linalg
from ._closed_loop import desired
from .._misc import spectral_norm
from ..systems._constants import dynamics_constants
from .._types import Array, Bool, Float, Scalar

LEMMA_RULE = (
    "The lemma |Omega(t)| <= rho(s) w (FSFB: rho1(|x|) |r|, x = (e, r); output feedback: rho3(|z|) |z|), with "
    "Omega = tau_f - Y_df theta, is evaluated at every saved time, with the law's own bounding function and with "
    "the appendix's (its constants computed from the plant: clx.systems.dynamics_constants); a run's margin is "
    "max_t |Omega| / (rho(s) w), and above 1 the lemma fails along that run. The a-priori floor bound is "
    "(1 / lambda_min(A)) sum_i |Y_i| rho(s_i) w_i at the recording instants (never from U_i): it can fail."
)
RESIDUAL_WEIGHT_FLOOR = 1e-9  # w below this (e.g. r = 0 at rest) leaves the point out of the margin


def lemma_series(controller, system, trajectory, ts: Float[Array, " T"], states, constants, zeta_d1):
    """``(|Omega|, w, rho_own, rho_appendix)`` at each saved time (``states``: ``Solution.state``),
    or ``None`` when the law bounds no residual."""

    def one(t, s):
        des = desired(system, trajectory, t, False)
        terms = controller.residual_lemma(s.ctrl, s.q, s.dq, des, constants, zeta_d1)
        if terms is None:
            return None
        omega = jnp.linalg.norm(s.tau_f - s.Y_df @ system.theta)
        return (omega, *terms)

    probe = jax.eval_shape(one, ts[0], jax.tree_util.tree_map(lambda a: a[0], states))
    if probe is None:
        return None
    return jax.vmap(one)(ts, states)


def lemma_margin(omega, w, rho) -> Scalar:
    """``max_t |Omega| / (rho w)`` over the saved times with ``w > RESIDUAL_WEIGHT_FLOOR`` (NaN when
    there are none, or a value is non-finite)."""
    use = jnp.isfinite(omega) & jnp.isfinite(w) & (w > RESIDUAL_WEIGHT_FLOOR)
    ratio = jnp.where(use, omega / jnp.where(use, rho * w, 1.0), -jnp.inf)
    m = jnp.max(ratio)
    return jnp.where(jnp.any(use) & jnp.all(jnp.isfinite(omega) | ~use), m, jnp.nan)


def apriori_floor_bound(Y: Float[Array, "N n p"], recorded: Bool[Array, " N"], w: Float[Array, " N"],
                        rho: Float[Array, " N"]) -> Scalar:
    """``(1 / lambda_min(A)) sum_i |Y_i| rho_i w_i`` over the recorded entries of one window
    (``A = sum Y_i^T Y_i``); NaN when ``A`` is singular."""
    mask = recorded.astype(Y.dtype)
    A = jnp.einsum("i,inp,inq->pq", mask, Y, Y)
    eig = linalg.eigvalsh(A)
    well_posed = eig[0] > 1e-12 * jnp.maximum(eig[-1], 1e-300)
    total = jnp.sum(jnp.where(recorded, spectral_norm(Y) * rho * w, 0.0))
    return jnp.where(well_posed, total / jnp.where(well_posed, eig[0], 1.0), jnp.nan)


def lemma_metrics(controller, system, trajectory, sol, entry_times, qs) -> dict:
    """The per-sample lemma columns of one run: ``omega_ratio_max`` (``max_t |Omega| / w``),
    ``lemma_margin_own`` and ``lemma_margin_appendix`` (``lemma_margin`` with each bounding
    function), ``apriori_bound_own`` and ``apriori_bound_appendix`` (``apriori_floor_bound`` over
    the active window). ``sol``: a ``Solution`` saved with ``save_state=True`` at times that include
    every stack entry's instant ``entry_times`` (W, N; entries not recorded are ignored); ``qs``: the
    joint samples of the plant constants. All NaN when the law bounds no residual, or the run failed."""
    nan = jnp.full((), jnp.nan, sol.ts.dtype)
    names = ("omega_ratio_max", "lemma_margin_own", "lemma_margin_appendix", "apriori_bound_own",
             "apriori_bound_appendix")
    constants = dynamics_constants(system, qs)
    zeta_d1 = jnp.max(jax.vmap(lambda t: jnp.linalg.norm(desired(system, trajectory, t, False).dqd))(sol.ts))
    series = lemma_series(controller, system, trajectory, sol.ts, sol.state, constants, zeta_d1)
    if series is None:
        return {k: nan for k in names}
    omega, w, rho_own, rho_app = series
    active = jnp.maximum(jnp.sum(jnp.all(sol.stack_recorded, axis=1)) - 1, 0)
    Y, recorded = sol.stack_Y[active], sol.stack_recorded[active]
    # the saved row of each entry's instant (saved exactly there; an unrecorded entry's row is unused)
    rows = jnp.clip(jnp.searchsorted(sol.ts, jnp.nan_to_num(entry_times[active])), 0, sol.ts.shape[0] - 1)
    out = dict(
        omega_ratio_max=lemma_margin(omega, w, jnp.ones_like(w)),
        lemma_margin_own=lemma_margin(omega, w, rho_own),
        lemma_margin_appendix=lemma_margin(omega, w, rho_app),
        apriori_bound_own=apriori_floor_bound(Y, recorded, w[rows], rho_own[rows]),
        apriori_bound_appendix=apriori_floor_bound(Y, recorded, w[rows], rho_app[rows]),
    )
    return {k: jnp.where(sol.status == 0, v, jnp.nan) for k, v in out.items()}
