"""Closed-loop simulation: plant + filters + controller, integrated by diffrax in segments
between the stack's recording instants, so that ``U_i = tau_f(t_i)`` is recorded exactly at
``t_i`` (never at a rejected or intermediate solver stage)."""

import enum

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from ._closed_loop import ClosedLoopState, closed_loop, closed_loop_vector_field, desired, initial_controller_state, measure
from ..controllers._controller import AbstractController, Filters, RecordEvent
from ..solvers._lockstep import SegmentResult, lockstep_segment
from .._misc import errors_as_nan, is_concrete
from ._saturation import checked_torque_limit
from ._solver_choice import resolve_solver
from ..solvers._stepsize import GuardedConstantStep, GuardedController, diverged, fixed_step, rms_norm
from ..stacks._policy import StackEntry
from ..stacks._stack import (
    CLTerm, Schedule, Stack, StackMemory, filter_inputs_known, lambda_min, schedule, segments, stack_regressors,
)
from ..systems._system import AbstractSystem
from ..trajectories._trajectory import AbstractTrajectory
from .._types import Array, Bool, Float, Int, Scalar


class Status(enum.IntEnum):
    """Per-run outcome. ``DIVERGED``: a state norm crossed the bound or became non-finite."""

    OK = 0
    MAX_STEPS = 1
    DIVERGED = 2


STATUS_NAMES = tuple(s.name.lower() for s in Status)

class Solution(eqx.Module):
    """A closed-loop run, saved at ``ts`` (the last is ``t1``). After a failure (``status != 0``)
    the saved values past ``t_end`` are NaN. ``y_norm`` is the norm of the theorem's error vector
    (``y = (e, r, theta_tilde)`` for Theorem 1, ``v = (e, e_f, eta, theta_tilde)`` for 2 and 3).
    ``lambda_min_stack``: ``lambda_min(sum Y_i^T Y_i)`` over the first window's recorded entries
    (instants at or after ``t1`` are never recorded and do not count): the offline ``Y_df(t_i)``
    unless the controller records its own regressors (integral-CL baseline)."""

    ts: Float[Array, " T"]
    q: Float[Array, "T n"]
    dq: Float[Array, "T n"]
    e: Float[Array, "T n"]
    theta_hat: Float[Array, "T p"]
    theta_tilde: Float[Array, "T p"]
    tau: Float[Array, "T n"]
    tau_f: Float[Array, "T n"]
    y_norm: Float[Array, " T"]
    status: Int[Array, ""]
    t_end: Scalar
    num_steps: Int[Array, ""]
    lambda_min_stack: Scalar
    stack_Y: Float[Array, "W N n p"]
    stack_U: Float[Array, "W N n"]
    stack_recorded: Bool[Array, "W N"]
    assumption1: Bool[Array, ""]
    state: ClosedLoopState | None  # the full ODE state at ts (when save_state=True)
    final_state: ClosedLoopState
    stack_times: Float[Array, "W N"] | None = None  # each entry's instant, for a stack with an online policy


def _status_of(code: Int[Array, "*b"], crossed: Bool[Array, "*b"]) -> Int[Array, "*b"]:
    """``Status`` of a segment from its diffrax result's code and whether it crossed the bound."""
    ok, max_steps = diffrax.RESULTS.successful._value, diffrax.RESULTS.max_steps_reached._value
    status = jnp.where(code == ok, Status.OK, jnp.where(code == max_steps, Status.MAX_STEPS, Status.DIVERGED))
    return jnp.where(crossed, Status.DIVERGED, status).astype(jnp.int32)

def simulate(
    system: AbstractSystem,
    controller: AbstractController,
    trajectory: AbstractTrajectory,
    stack: Stack,
    *,
    q0,
    theta_hat0,
    t1: float,
    dq0=None,
    ts=None,
    n_save: int = 201,
    solver: diffrax.AbstractSolver | str | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-8,
    max_steps: int = 100_000,
    divergence_bound: float = 1e6,
    dt0: float | None = None,
    save_state: bool = False,
    perturbation=None,
    lockstep: bool = False,
    torque_limit=None,
) -> Solution:
    """Simulate one closed-loop run from ``t = 0`` to ``t1``.

    ``q0``, ``theta_hat0``: initial joint positions and parameter estimate; ``dq0`` defaults to
    zero (Assumption 1; a non-zero value is a deliberate violation, flagged by
    ``Solution.assumption1``). ``ts``: save times (default ``n_save`` points on ``[0, t1]``).
    ``solver``: a name in ``clx.SOLVERS`` (default ``"auto"``: ``"kencarp5"``, i.e. ``clx.IMEXKenCarp``
    with the CL term implicit and the rest explicit, for a law that exposes ``cl_gain``, else
    ``"tsit5"``; see ``clx.auto_solver``) or any diffrax solver: one with an error estimate gets a
    PID step-size controller, one without (``diffrax.Euler()``, name ``"euler"``) constant steps
    of ``dt0`` (required then), so that a discrete-time loop is reproduced step for step (its stack
    then stores the loop's own filter ``Y_df(t_i)``, not the offline solve's); every
    save time, recording instant and ``t1`` must then be a multiple of ``dt0`` (a boundary off the
    grid would split a step; those on it are taken as ``k dt0``). ``dt0`` of an adaptive solver is
    only its first step.
    ``max_steps`` bounds each segment between recording instants. The run never raises on a
    numerical failure: ``Solution.status`` says ``ok``, ``max_steps`` or ``diverged``.
    ``t1``, tolerances and sizes are static (Python numbers); arrays may be traced, so
    ``jit``, ``vmap`` and ``grad`` compose with this function.
    ``perturbation``: robustness inputs (``clx.Perturbation``); ``None`` skips them entirely.
    ``torque_limit``: actuator saturation, a number or one per joint (``> 0``): the plant, the
    torque filter and the saved ``tau`` get ``clip(tau, -limit, limit)``; ``None`` (default): no limit.
    ``lockstep``: under ``jax.vmap``, every run of the batch takes the batch's steps (one
    diffeqsolve per segment for the whole batch, the step set by the largest error ratio of the
    runs that are still ok): the time, the desired trajectory and the step-size control are
    computed once per step for the batch, which makes a batch of similar runs 1.2-1.8x faster
    (benchmarks/notes.md, ninth round). Each run still meets the tolerance, at least as well as
    alone; its result differs from its single run by the tolerance, not by rounding.
    ``num_steps`` is the batch's. A run that diverges stops taking part in the step choice; a
    segment in which the batch runs out of steps is solved again run by run, so only the runs
    that need more steps are flagged. Without ``vmap`` it has no effect.
    """
    t1 = float(t1)
    if not t1 > 0:
        raise ValueError(f"t1 must be positive, got {t1}")
    n, p = system.n, system.p
    controller.check_dims(n, p)
    dtype = jnp.result_type(float)
    q0 = jnp.asarray(q0, dtype)
    theta_hat0 = jnp.asarray(theta_hat0, dtype)
    dq0 = jnp.zeros((n,), dtype) if dq0 is None else jnp.asarray(dq0, dtype)
    if q0.shape != (n,) or dq0.shape != (n,):
        raise ValueError(f"q0 and dq0 must have shape ({n},), got {q0.shape} and {dq0.shape}")
    if theta_hat0.shape != (p,):
        raise ValueError(f"theta_hat0 must have shape ({p},), got {theta_hat0.shape}")
    ts = np.linspace(0.0, t1, int(n_save)) if ts is None else ts
    ts = jnp.asarray(ts, dtype)
    if ts.ndim != 1 or ts.shape[0] < 1:
        raise ValueError(f"ts must be a non-empty vector, got shape {ts.shape}")
    if not isinstance(ts, jax.core.Tracer):
        t_np = np.asarray(ts)
        if t_np[0] < 0 or t_np[-1] > t1 or np.any(np.diff(t_np) < 0):
            raise ValueError(f"ts must be non-decreasing within [0, t1={t1}]")
    # Resolved here, where the law's gains are still concrete values (inside the jitted solve they
    # are traced, and a concrete k_theta = 0 could no longer be seen by "auto").
    solver = resolve_solver(
        solver, controller,
        lambda: initial_controller_state(system, controller, trajectory, q0, dq0, theta_hat0, perturbation),
    )
    for name, value in (("rtol", rtol), ("atol", atol), ("divergence_bound", divergence_bound)):
        if not float(value) > 0:
            raise ValueError(f"{name} must be positive, got {value}")
    torque_limit = checked_torque_limit(torque_limit, n, dtype)
    sched = schedule(stack, t1)
    if fixed_step(solver):
        check_step_grid(dt0, sched.boundaries(stack, t1), ts)
        lockstep = False  # every run of a batch already takes the same steps
    # Known before the run in every experiment (fixed beta, trajectory and instants): solved once,
    # outside this run's program (clx.filtered_desired_regressor).
    stack_Y = None
    if not stack.online and filter_inputs_known(system, trajectory, controller.filter_gain(), stack.times):
        stack_Y = stack_regressors(system, trajectory, stack, controller.filter_gain(), sched.num_windows)
    with errors_as_nan():
        return _simulate(
            system,
            controller,
            trajectory,
            stack,
            stack_Y,
            q0,
            dq0,
            theta_hat0,
            ts,
            sched,
            on_step_grid(segments(sched, stack, t1, ts), dt0 if fixed_step(solver) else None),
            t1,
            solver,
            float(rtol),
            float(atol),
            int(max_steps),
            float(divergence_bound),
            None if dt0 is None else float(dt0),
            bool(save_state),
            perturbation,
            bool(lockstep),
            torque_limit,
        )


def check_step_grid(dt0, boundaries, ts) -> None:
    """Raise ``ValueError`` unless ``dt0`` is positive and the concrete segment boundaries
    (recording instants, save times, ``t1``) lie on its grid (to 1e-6 of a step)."""
    if dt0 is None or not float(dt0) > 0:
        raise ValueError(f"a fixed-step solver (no error estimate, e.g. diffrax.Euler) needs dt0 > 0, got {dt0}")
    dt0 = float(dt0)
    for what, times in (("recording instant (and t1)", boundaries), ("save time", ts)):
        if not is_concrete(times):
            continue
        times = np.asarray(times, float)
        steps = times / dt0
        off = np.flatnonzero(np.abs(steps - np.round(steps)) > 1e-6 * np.maximum(1.0, np.abs(steps)))
        if off.size:
            raise ValueError(f"with the fixed step dt0 = {dt0:g} every {what} must be a multiple of dt0 (a boundary off "
                             f"the grid splits a step); {times[off[0]]:g} is not")


def on_step_grid(segment_table, dt0):
    """With a fixed step, the segments' ends snapped to the nearest multiple of ``dt0``: boundaries
    a rounding apart (a save time and a stack instant computed differently) then coincide, and no
    sliver step is taken between them."""
    (ta, tb, kind, window, slot), save_segment = segment_table
    if dt0 is None:
        return segment_table
    xp = np if is_concrete(tb) else jnp
    tb = xp.round(tb / dt0) * float(dt0)
    ta = xp.concatenate([xp.zeros((1,), tb.dtype), tb[:-1]])
    return (ta, tb, kind, window, slot), save_segment


def _where(pred, a, b):
    return jtu.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


def _depending_on(inputs, tree):
    """``tree`` unchanged, but formally depending on every array of ``inputs`` (``where(p, x, x)``
    is ``x`` for any ``p``). Under ``jax.vmap`` the segment scan's carry then starts batched where
    the run's inputs are, and JAX batches the scan body once: its scan rule batches the body again
    whenever a carry that started unbatched (the step count, the empty stack) comes out batched.
    For the default experiment's program: 52 instead of 73 ``batch_jaxpr`` calls, ~1.5 s less
    tracing (benchmarks/notes.md, eleventh round)."""
    p = jnp.bool_(True)
    for x in jtu.tree_leaves(eqx.filter(inputs, eqx.is_array)):
        p = p & jnp.all(x == x)
    return jtu.tree_map(lambda x: jnp.where(p, x, x), tree)


@eqx.filter_jit
def _simulate(
    system, controller, trajectory, stack, stack_Y, q0, dq0, theta_hat0, ts, sched: Schedule, segment_table, t1,
    solver, rtol, atol, max_steps, divergence_bound, dt0, save_state, perturbation=None, lockstep=False,
    torque_limit=None,
):
    n, p = system.n, system.p
    dtype = q0.dtype
    if stack.online:  # the policy's slots, empty; no offline regressors (its entries are the run's own)
        Y = jnp.zeros((1, stack.slots, n, p), dtype)
    elif stack_Y is None:
        Y = stack_regressors(system, trajectory, stack, controller.filter_gain(), sched.num_windows)
    else:
        Y = stack_Y
    memory0 = StackMemory.empty(Y, with_times=stack.online)
    policy = stack.recording_policy
    # A run's own Y_df(t_i) where the law names no regressor: online (no offline entry exists) and
    # on constant steps (a discrete-time loop stores its own filter).
    own_filter = stack.online
    ctrl0 = initial_controller_state(system, controller, trajectory, q0, dq0, theta_hat0, perturbation)
    state0 = ClosedLoopState(
        q=q0, dq=dq0, tau_f=jnp.zeros((n,), dtype), Y_df=jnp.zeros((n, p), dtype), ctrl=ctrl0
    )

    def outputs(t, s, args):
        _, tau, des = closed_loop(t, s, args[:4], perturbation, torque_limit)
        out = dict(
            q=s.q,
            dq=s.dq,
            e=des.qd - s.q,
            theta_hat=controller.theta_hat(s.ctrl, measure(controller, s.q, s.dq, t, perturbation), des),
            tau=tau,
            tau_f=s.tau_f,
            y_norm=jnp.linalg.norm(controller.error_vector(s.ctrl, s.q, s.dq, des, system.theta)),
        )
        if save_state:
            out["state"] = s
        return out

    # One trace of the vector field for all of a step's stages and every segment (a jit inside the
    # solve, inlined by XLA): tracing and batching the program take half the time (12.6-14.0 s ->
    # 5.1-6.8 s for the default config's experiment program, compile time unchanged).
    term = diffrax.ODETerm(eqx.filter_jit(closed_loop_vector_field))
    constant_steps = fixed_step(solver)
    if constant_steps:
        step_controller = GuardedConstantStep(bound=divergence_bound)
    else:
        step_controller = GuardedController(
            pid=diffrax.PIDController(rtol=rtol, atol=atol, norm=rms_norm), bound=divergence_bound
        )

    # Segments between the recording instants and the save times, in time order (``segments``, built
    # before the jit). Each segment is one diffeqsolve; at its end the state is saved and/or U_i recorded.
    xs, save_segment = segment_table

    def loop_args(memory):
        if torque_limit is None:  # the unlimited loop's arguments, unchanged
            return (system, controller, trajectory, CLTerm.from_memory(memory), perturbation)
        return (system, controller, trajectory, CLTerm.from_memory(memory), perturbation, torque_limit)

    static_args = eqx.partition(loop_args(memory0), eqx.is_array)[1]

    def solve_one(ta, tb, alive, dt, y0, run_args):
        args = eqx.combine(run_args, static_args)
        sol = diffrax.diffeqsolve(
            term, solver, ta, jnp.where(alive, tb, ta), dt, y0, args=args,
            saveat=diffrax.SaveAt(t1=True), stepsize_controller=step_controller,
            max_steps=max_steps, throw=False,
        )
        return SegmentResult(
            y1=jtu.tree_map(lambda a: a[0], sol.ys), t_reached=sol.ts[0], num_steps=sol.stats["num_steps"],
            result=sol.result._value, crossed=jnp.zeros((), bool),
        )

    solve = solve_one
    if lockstep:
        solve = lockstep_segment(solve_one, term, solver, rtol, atol, max_steps, divergence_bound,
                                 lambda run_args: eqx.combine(run_args, static_args))

    def segment(carry, x):
        state, memory, policy_state, status, t_end, steps, dt = carry
        ta, tb, kind, window, slot = x
        alive = status == Status.OK
        args = loop_args(memory)
        run_args = eqx.filter(args, eqx.is_array)
        sol = solve(ta, tb, alive, dt, _where(alive, state, state0), run_args)
        seg_steps = sol.num_steps
        if not constant_steps:  # the next segment starts with this one's mean accepted step (PID adapts it)
            dt = jnp.where(alive & (seg_steps > 0), (sol.t_reached - ta) / jnp.maximum(seg_steps, 1), dt)
        state = _where(alive, sol.y1, state)
        t_end = jnp.where(alive, sol.t_reached, t_end)
        steps = steps + jnp.where(alive, seg_steps, 0)
        status = jnp.where(alive, _status_of(sol.result, sol.crossed), status)
        out = outputs(t_end, state, args)
        # A stack instant: the segment ends exactly at t_i; the law forms the candidate, the policy decides.
        event = record_event(system, controller, trajectory, tb, state, out["tau"], memory, args, perturbation,
                             torque_limit)
        entry = controller.record(state.ctrl, event)
        if entry.Y is None and (own_filter or constant_steps):
            entry = StackEntry(Y=state.Y_df, U=entry.U, rho=entry.rho)
        recorded, new_policy_state, kept = policy.update(memory, policy_state, entry, tb, window, slot)
        ctrl = controller.after_record(state.ctrl, event, kept)
        at_instant = (status == Status.OK) & (kind == 0)
        memory = _where(at_instant, recorded, memory)
        policy_state = _where(at_instant, new_policy_state, policy_state)
        if ctrl is not state.ctrl:  # the law changes its own state at a stack instant
            state = eqx.tree_at(lambda s: s.ctrl, state, _where(at_instant, ctrl, state.ctrl))
        return (state, memory, policy_state, status, t_end, steps, dt), out

    dt_init = jnp.asarray(1e-4 * t1 if dt0 is None else dt0, dtype)
    # A run that starts beyond the bound is diverged at t = 0 (later states are checked by the
    # step-size controller after every accepted step).
    status0 = jnp.where(diverged(state0, divergence_bound), Status.DIVERGED, Status.OK).astype(jnp.int32)
    carry0 = (state0, memory0, policy.init(memory0), status0, jnp.zeros((), dtype), jnp.zeros((), jnp.int32), dt_init)
    carry0 = _depending_on((system, controller, trajectory, perturbation, q0, dq0, theta_hat0, ts, Y), carry0)
    (state, memory, _, status, t_end, steps, _), outs = jax.lax.scan(segment, carry0, xs)
    saved = jtu.tree_map(lambda a: a[save_segment], outs)
    after_end = ts > t_end
    saved = jtu.tree_map(
        lambda a: jnp.where(after_end.reshape((-1,) + (1,) * (a.ndim - 1)), jnp.nan, a), saved
    )
    theta_hat = saved["theta_hat"]
    return Solution(
        ts=ts,
        q=saved["q"],
        dq=saved["dq"],
        e=saved["e"],
        theta_hat=theta_hat,
        theta_tilde=system.theta - theta_hat,
        tau=saved["tau"],
        tau_f=saved["tau_f"],
        y_norm=saved["y_norm"],
        status=status,
        t_end=t_end,
        num_steps=steps,
        lambda_min_stack=lambda_min(memory.Y[0], memory.recorded[0]),
        stack_Y=memory.Y,
        stack_U=memory.U,
        stack_recorded=memory.recorded,
        assumption1=jnp.all(dq0 == 0),
        state=saved.get("state"),
        final_state=state,
        stack_times=memory.times,
    )


def record_event(system, controller, trajectory, t, state: ClosedLoopState, tau, memory, args, perturbation,
                 torque_limit=None) -> RecordEvent:
    """What the law sees at stack instant ``t`` (``clx.controllers.RecordEvent``); the measured
    acceleration only for a law that declares ``uses_acceleration``."""
    des = desired(system, trajectory, t, controller.needs_regressor_rate)
    meas = measure(controller, state.q, state.dq, t, perturbation)
    ddq = Y_measured = None
    if controller.uses_acceleration:
        ddq = closed_loop(t, state, args[:4], perturbation, torque_limit)[0].dq
        Y_measured = system.regressor(state.q, state.dq, ddq)
    return RecordEvent(t=jnp.asarray(t, state.q.dtype), meas=meas, des=des, tau=tau,
                       filters=Filters(state.tau_f, state.Y_df), ddq=ddq, Y_measured=Y_measured, memory=memory)
