"""The proof's Lyapunov argument checked along the runs: ``V(t)`` and the terms of ``dV/dt``.

A law that names its Lyapunov function (the optional ``lyapunov`` member of the controller
contract; Theorem 1's ``FSFB`` does) gives ``V`` and the terms of its derivative at each saved
state, evaluated with the CL term active at that instant and the applied torque. The proof's
step (VdotUpper) is ``dV/dt <= -gamma |y|^2``; ``LYAPUNOV_RULE`` states how a run is judged
against it and which term is named as the one that breaks it.

Traceable on one run; a batch is a ``jax.vmap``.
"""

import jax
import jax.numpy as jnp

from ._closed_loop import desired, measure
from ..stacks._stack import CLTerm, StackMemory
from .._types import Array, Scalar

LYAPUNOV_RULE = (
    "The law's Lyapunov function V and the terms of dV/dt are evaluated at every saved time with the CL term "
    "active then and the applied torque (their sum is dV/dt: checked against a numerical derivative of V). From "
    "the last recording instant on (when the stack's lambda_min, which the proof's gamma uses, is reached), the "
    "proof's step dV/dt <= -gamma |y|^2 is tested at each saved time; the first time it fails is recorded, with "
    "the term of dV/dt that is largest there (the one the proof's bound does not contain)."
)
# relative slack of the test dV/dt <= -gamma |y|^2 (rounding of the terms' sum)
VDOT_SLACK = 1e-9


def _memory_at(Y, U, recorded, times, t) -> CLTerm:
    """The CL term the run used at ``t``: entries recorded at instants ``<= t``, in the newest
    window complete by then (window 0 until one completes)."""
    seen = recorded & (times <= t)
    rho = jnp.zeros(recorded.shape, U.dtype)
    return CLTerm.from_memory(StackMemory(Y=Y, U=U, rho=rho, recorded=seen))


def lyapunov_series(controller, system, trajectory, sol, entry_times) -> tuple | None:
    """``(V, terms, bound)`` at each saved time of ``sol`` (saved with ``save_state=True``), ``terms``
    a dict of ``(T,)`` series; ``None`` when the law names no Lyapunov function."""

    def one(t, s, tau):
        des = desired(system, trajectory, t, False)
        cl = _memory_at(sol.stack_Y, sol.stack_U, sol.stack_recorded, entry_times, t)
        return controller.lyapunov(s.ctrl, s.q, s.dq, des, system.theta, system, cl, tau)

    first = jax.tree_util.tree_map(lambda a: a[0], sol.state)
    if jax.eval_shape(one, sol.ts[0], first, sol.tau[0]) is None:
        return None
    return jax.vmap(one)(sol.ts, sol.state, sol.tau)


def vdot_bound_violation(ts, vdot, bound, t_from, scale=None) -> Scalar:
    """First saved ``t >= t_from`` with ``dV/dt > bound`` beyond ``VDOT_SLACK`` of ``scale`` (the sum
    of the terms' magnitudes, whose rounding the sum carries; default ``|dV/dt|``) or of ``|bound|``;
    NaN: never, or no bound (``bound`` NaN)."""
    scale = jnp.abs(vdot) if scale is None else scale
    slack = VDOT_SLACK * jnp.maximum(scale, jnp.abs(bound))
    violated = (ts >= t_from) & jnp.isfinite(bound) & ((vdot > bound + slack) | ~jnp.isfinite(vdot))
    return jnp.where(jnp.any(violated), ts[jnp.argmax(violated)], jnp.nan)


def lyapunov_metrics(controller, system, trajectory, sol, entry_times) -> tuple[dict, Array | None]:
    """The per-sample columns ``vdot_bound_violated_at`` (``vdot_bound_violation`` from the last
    recorded instant, with the proof's bound, e.g. ``-gamma |y|^2``) and ``vdot_breaking_term`` (index,
    in the law's term order (sorted by name, as pytrees order a dict), of the largest term at that time; -1: none), and the ``(T, K)``
    series ``[V, dV/dt, bound, terms...]`` for the kept trajectories (``None``: the law
    names no Lyapunov function, then the columns are NaN / -1)."""
    series = lyapunov_series(controller, system, trajectory, sol, entry_times)
    if series is None:
        return dict(vdot_bound_violated_at=jnp.full((), jnp.nan), vdot_breaking_term=jnp.asarray(-1)), None
    V, terms, bound = series
    stacked = jnp.stack(list(terms.values()), axis=-1)
    vdot = jnp.sum(stacked, axis=-1)
    recorded_times = jnp.where(sol.stack_recorded, entry_times, -jnp.inf)
    t_from = jnp.max(recorded_times)
    at = vdot_bound_violation(sol.ts, vdot, bound, t_from, scale=jnp.sum(jnp.abs(stacked), axis=-1))
    row = jnp.argmax(sol.ts >= jnp.nan_to_num(at, nan=jnp.inf))
    breaking = jnp.where(jnp.isfinite(at), jnp.argmax(stacked[row]), -1)
    failed = sol.status != 0
    columns = dict(vdot_bound_violated_at=jnp.where(failed, jnp.nan, at),
                   vdot_breaking_term=jnp.where(failed, -1, breaking))
    return columns, jnp.concatenate([V[:, None], vdot[:, None], bound[:, None], stacked], axis=-1)


def lyapunov_names(controller, system, trajectory) -> tuple[str, ...]:
    """The names of ``lyapunov_metrics``'s ``(T, K)`` series: ``V, vdot, vdot_bound`` and the law's
    terms in its order (from an abstract evaluation; ``()`` when the law names no Lyapunov function)."""

    def probe():
        des = desired(system, trajectory, 0.0, False)
        state = controller.init(measure(controller, des.qd, des.dqd), des, jnp.zeros(system.p))
        p = system.p
        cl = CLTerm(A=jnp.zeros((p, p)), b=jnp.zeros(p), size=1, lambda_d=jnp.zeros(()), rho_bar=jnp.zeros(()))
        return controller.lyapunov(state, des.qd, des.dqd, des, system.theta, system, cl, jnp.zeros(system.n))

    out = jax.eval_shape(probe)
    return () if out is None else ("V", "vdot", "vdot_bound", *out[1].keys())
