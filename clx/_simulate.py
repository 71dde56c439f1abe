"""Closed-loop simulation: plant + filters + controller, integrated by diffrax in segments
between the stack's recording instants, so that ``U_i = tau_f(t_i)`` is recorded exactly at
``t_i`` (never at a rejected or intermediate solver stage)."""

import contextlib
import enum

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from ._controller import AbstractController, Desired, Filters, Measurement
from ._misc import as_float_array, is_concrete
from ._rk import unrolled
from ._solver import ETDRK4, IMEXKenCarp, JacobianBlock, cl_operator
from ._stepsize import GuardedController, diverged, rms_norm
from ._stack import CLTerm, Schedule, Stack, StackMemory, lambda_min, schedule, segments, stack_regressors
from ._system import AbstractSystem
from ._trajectory import AbstractTrajectory
from ._types import Array, Bool, Float, Int, JointVector, ParamVector, Regressor, Scalar


class Status(enum.IntEnum):
    """Per-run outcome. ``DIVERGED``: a state norm crossed the bound or became non-finite."""

    OK = 0
    MAX_STEPS = 1
    DIVERGED = 2


STATUS_NAMES = tuple(s.name.lower() for s in Status)


class ClosedLoopState(eqx.Module):
    """ODE state: plant ``q, dq``, filters ``tau_f, Y_df`` and the controller's own state."""

    q: JointVector
    dq: JointVector
    tau_f: JointVector
    Y_df: Regressor
    ctrl: object


def desired(system: AbstractSystem, trajectory: AbstractTrajectory, t, with_rate: bool) -> Desired:
    """Desired signals at ``t``; ``d/dt Y_d`` by jvp through the trajectory and the regressor."""

    def regressor_at(s):
        qd, dqd, ddqd = trajectory.derivatives(s, 2)
        return system.regressor(qd, dqd, ddqd), (qd, dqd, ddqd)

    t = jnp.asarray(t, dtype=jnp.result_type(float))
    if with_rate:
        Yd, dYd, (qd, dqd, ddqd) = jax.jvp(regressor_at, (t,), (jnp.ones_like(t),), has_aux=True)
    else:
        (Yd, (qd, dqd, ddqd)), dYd = regressor_at(t), None
    return Desired(qd=qd, dqd=dqd, ddqd=ddqd, Yd=Yd, dYd=dYd)


def measure(controller: AbstractController, q, dq, t=None, perturbation=None) -> Measurement:
    """The sensors: an output-feedback controller is never given the velocity."""
    if perturbation is not None:  # sensor noise (clx._perturbation.Perturbation)
        q, dq = perturbation.sensed(t, q, dq)
    return Measurement(q=q, dq=dq if controller.uses_velocity else None)


def initial_controller_state(system, controller, trajectory, q0, dq0, theta_hat0, perturbation=None):
    """The law's state at ``t = 0`` from the first measurement and the desired signals."""
    des0 = desired(system, trajectory, 0.0, controller.needs_regressor_rate)
    return controller.init(measure(controller, q0, dq0, 0.0, perturbation), des0, theta_hat0)


def closed_loop(t, s: ClosedLoopState, args, perturbation=None) -> tuple[ClosedLoopState, JointVector, Desired]:
    """Time derivative of the closed-loop state, with the torque and desired signals at ``t``."""
    system, controller, trajectory, cl = args
    des = desired(system, trajectory, t, controller.needs_regressor_rate)
    meas = measure(controller, s.q, s.dq, t, perturbation)
    tau, d_ctrl = controller.control(t, s.ctrl, meas, des, Filters(s.tau_f, s.Y_df), cl)
    if perturbation is None:
        ddq = system.forward_dynamics(s.q, s.dq, tau)
    else:  # disturbance, Coulomb friction, parameter drift
        ddq = perturbation.forward_dynamics(t, system, s.q, s.dq, tau)
    beta = controller.beta
    ds = ClosedLoopState(q=s.dq, dq=ddq, tau_f=beta * (tau - s.tau_f), Y_df=beta * (des.Yd - s.Y_df), ctrl=d_ctrl)
    return ds, tau, des


def closed_loop_vector_field(t, s, args):
    return closed_loop(t, s, args[:4], *args[4:])[0]  # args[4]: the optional perturbation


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


def _status_of(result) -> Int[Array, ""]:
    return jnp.where(
        result == diffrax.RESULTS.successful,
        Status.OK,
        jnp.where(result == diffrax.RESULTS.max_steps_reached, Status.MAX_STEPS, Status.DIVERGED),
    ).astype(jnp.int32)


def closed_loop_linear_part(t, s: ClosedLoopState, args) -> ClosedLoopState:
    """The CL term's linear block ``L`` of the closed loop at a segment's start, for ``ETDRK4`` and
    ``IMEXKenCarp``: a ``ModalOperator`` at the controller-state leaf named by
    ``controller.cl_gain`` (``None`` elsewhere, and everywhere for a law that does not expose it)."""
    _, controller, _, cl = args[:4]
    gains = controller.cl_gain(s.ctrl)
    if gains is None:
        ctrl = jtu.tree_map(lambda _: None, s.ctrl)
    else:
        ctrl = jtu.tree_map(lambda G: cl_operator(controller.k_theta, G, cl.A), gains)
    return ClosedLoopState(q=None, dq=None, tau_f=None, Y_df=None, ctrl=ctrl)


def closed_loop_arm_linear_part(t, s: ClosedLoopState, args) -> ClosedLoopState:
    """``closed_loop_linear_part`` plus the arm's state ``(q, dq)`` and the torque filter ``tau_f``
    as one ``JacobianBlock``, for ``IMEXKenCarp``: the feedback mode ``-M(q)^-1 (K_r + v_r + ...)``
    is taken implicitly with its forcing (the ``"kencarp5_arm"`` solver, the choice for large
    damping gains such as ``k_n1``, ``k_n2`` inside (kn01)/(kn02)). Each member is needed there:
    with ``dq`` alone, ``q`` is a stiff forcing of ``dq`` through ``v_r alpha e`` (2 of 8 runs of
    that config stalled at max_steps); with ``(q, dq)``, ``tau_f`` follows ``v_r r`` (3 of 64)."""
    ops = closed_loop_linear_part(t, s, args)
    for where in (lambda c: c.q, lambda c: c.dq, lambda c: c.tau_f):
        ops = eqx.tree_at(where, ops, JacobianBlock(), is_leaf=lambda x: x is None)
    return ops


SOLVERS = ("auto", "etdrk4", "kencarp5", "kencarp5_arm", "kencarp4", "tsit5")


DEFAULT_SOLVER = "auto"  # why: benchmarks/notes.md, "The solver (issue 9)" sections


def auto_solver(controller: AbstractController, ctrl_state) -> str:
    """The ``"auto"`` choice: ``"kencarp5"`` for a law that exposes its CL block through
    ``cl_gain`` (at the default gains 1.07-1.46x faster than Tsit5 on 20-s runs, 0.89x on 8-s
    ones; stiffness-insensitive in ``k_theta`` and ``Gamma``: benchmarks/notes.md, third round),
    ``"tsit5"`` for one that does not or whose ``k_theta`` is
    concretely zero (there KenCarp5 would run its 8-stage explicit part alone, where Tsit5 needs 6
    evaluations a step). ``ctrl_state``: the law's initial state, or its shapes
    (``jax.ShapeDtypeStruct``s): only the structure of ``cl_gain(ctrl_state)`` is read. A traced
    ``k_theta`` (a sampled gain under ``vmap``) counts as non-zero."""
    k_theta = getattr(controller, "k_theta", None)
    no_cl = k_theta is not None and is_concrete(k_theta) and not np.any(np.asarray(k_theta))
    exposes_cl = bool(jtu.tree_leaves(jax.eval_shape(controller.cl_gain, ctrl_state)))
    return "kencarp5" if exposes_cl and not no_cl else "tsit5"


def resolve_solver(solver, controller: AbstractController | None = None, init_state=None) -> diffrax.AbstractSolver:
    """``None``: ``DEFAULT_SOLVER``. ``"auto"``: ``auto_solver(controller, ...)`` on the shapes of
    ``init_state()`` (a function giving the law's initial state, traced abstractly).
    ``"kencarp5"``: ``IMEXKenCarp`` with the closed loop's CL operator implicit (the choice for
    stiff CL gains); ``"kencarp5_arm"``: the arm's ``(q, dq, tau_f)`` block implicit too (the
    choice for large damping gains); ``"kencarp4"``, ``"etdrk4"``: the other structured solvers;
    ``"tsit5"``: explicit Tsit5. A diffrax solver is used as given (explicit RK tableaus with
    unrolled stages); an unbound ``IMEXKenCarp`` or ``ETDRK4`` gets the closed loop's operator."""
    if solver is None or isinstance(solver, str):
        name = DEFAULT_SOLVER if solver is None else solver.lower()
        if name not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS} or a diffrax solver, got {solver!r}")
        if name == "auto":
            if controller is None:
                raise ValueError('solver "auto" needs the controller and its initial state')
            name = auto_solver(controller, jax.eval_shape(init_state))
        if name == "etdrk4":
            solver = ETDRK4()
        elif name == "kencarp5_arm":
            return IMEXKenCarp(linear_part=closed_loop_arm_linear_part, variant=5)
        elif name.startswith("kencarp"):
            solver = IMEXKenCarp(variant=int(name[-1]))
        else:
            solver = diffrax.Tsit5()
    if isinstance(solver, ETDRK4) and solver.linear_part is None:
        return ETDRK4(linear_part=closed_loop_linear_part)
    if isinstance(solver, IMEXKenCarp) and solver.linear_part is None:
        return IMEXKenCarp(linear_part=closed_loop_linear_part, variant=solver.variant)
    return unrolled(solver)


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
) -> Solution:
    """Simulate one closed-loop run from ``t = 0`` to ``t1``.

    ``q0``, ``theta_hat0``: initial joint positions and parameter estimate; ``dq0`` defaults to
    zero (Assumption 1; a non-zero value is a deliberate violation, flagged by
    ``Solution.assumption1``). ``ts``: save times (default ``n_save`` points on ``[0, t1]``).
    ``solver``: a name in ``clx.SOLVERS`` (default ``"auto"``: ``"kencarp5"``, i.e. ``clx.IMEXKenCarp``
    with the CL term implicit and the rest explicit, for a law that exposes ``cl_gain``, else
    ``"tsit5"``; see ``clx.auto_solver``) or any diffrax solver, with a PID step-size controller;
    ``max_steps`` bounds each segment between recording instants. The run never raises on a
    numerical failure: ``Solution.status`` says ``ok``, ``max_steps`` or ``diverged``.
    ``t1``, tolerances and sizes are static (Python numbers); arrays may be traced, so
    ``jit``, ``vmap`` and ``grad`` compose with this function.
    ``perturbation``: robustness inputs (``clx.Perturbation``); ``None`` skips them entirely.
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
    with _errors_as_nan():
        return _simulate(
            system,
            controller,
            trajectory,
            stack,
            q0,
            dq0,
            theta_hat0,
            ts,
            schedule(stack, t1),
            t1,
            solver,
            float(rtol),
            float(atol),
            int(max_steps),
            float(divergence_bound),
            None if dt0 is None else float(dt0),
            bool(save_state),
            perturbation,
        )


@contextlib.contextmanager
def _errors_as_nan():
    """Trace with equinox's runtime checks in ``nan`` mode (``EQX_ON_ERROR=nan`` for this trace
    only). diffrax guards a traced ``dt0``'s sign and the stack filter's save times with
    ``eqx.error_if``, which in the default ``raise`` mode lowers to host callbacks; a program
    with host callbacks is never written to JAX's persistent compilation cache. None of these
    checks can fire here (``dt0 > 0`` and the instants are validated by ``Stack``), and the run
    reports failures through ``Solution.status`` (``throw=False``) in any case."""
    try:
        import equinox._errors as eqx_errors
    except ImportError:  # pragma: no cover
        yield
        return
    if not hasattr(eqx_errors, "EQX_ON_ERROR"):  # pragma: no cover - equinox internals moved
        yield
        return
    old = eqx_errors.EQX_ON_ERROR
    eqx_errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        eqx_errors.EQX_ON_ERROR = old


def _where(pred, a, b):
    return jtu.tree_map(lambda x, y: jnp.where(pred, x, y), a, b)


@eqx.filter_jit
def _simulate(
    system, controller, trajectory, stack, q0, dq0, theta_hat0, ts, sched: Schedule, t1, solver, rtol, atol,
    max_steps, divergence_bound, dt0, save_state, perturbation=None,
):
    n, p = system.n, system.p
    dtype = q0.dtype
    Y = stack_regressors(system, trajectory, stack, controller.beta, sched.num_windows)
    memory0 = StackMemory.empty(Y)
    ctrl0 = initial_controller_state(system, controller, trajectory, q0, dq0, theta_hat0, perturbation)
    state0 = ClosedLoopState(
        q=q0, dq=dq0, tau_f=jnp.zeros((n,), dtype), Y_df=jnp.zeros((n, p), dtype), ctrl=ctrl0
    )

    def outputs(t, s, args):
        _, tau, des = closed_loop(t, s, args[:4], perturbation)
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

    term = diffrax.ODETerm(closed_loop_vector_field)
    step_controller = GuardedController(
        pid=diffrax.PIDController(rtol=rtol, atol=atol, norm=rms_norm), bound=divergence_bound
    )

    # Segments between the recording instants and the save times, in time order. Each segment is
    # one diffeqsolve; at its end the state is saved and/or U_i recorded.
    xs, save_segment = segments(sched, stack, t1, ts)

    def segment(carry, x):
        state, memory, status, t_end, steps, dt = carry
        ta, tb, kind, window, slot = x
        alive = status == Status.OK
        tb_run = jnp.where(alive, tb, ta)
        args = (system, controller, trajectory, CLTerm.from_memory(memory), perturbation)
        sol = diffrax.diffeqsolve(
            term, solver, ta, tb_run, dt, _where(alive, state, state0), args=args,
            saveat=diffrax.SaveAt(t1=True), stepsize_controller=step_controller,
            max_steps=max_steps, throw=False,
        )
        y1 = jtu.tree_map(lambda a: a[0], sol.ys)
        seg_steps = sol.stats["num_steps"]
        # Next segment starts with this one's mean accepted step (the PID controller adapts it).
        dt = jnp.where(alive & (seg_steps > 0), (sol.ts[0] - ta) / jnp.maximum(seg_steps, 1), dt)
        state = _where(alive, y1, state)
        t_end = jnp.where(alive, sol.ts[0], t_end)
        steps = steps + jnp.where(alive, seg_steps, 0)
        status = jnp.where(alive, _status_of(sol.result), status)
        out = outputs(t_end, state, args)
        # Record U_i = tau_f(t_i): the segment ends exactly at t_i.
        des = desired(system, trajectory, tb, False)
        meas = measure(controller, state.q, state.dq, tb, perturbation)
        recorded = memory.record(
            window,
            slot,
            state.tau_f,
            controller.record_value(meas, des),
            controller.record_regressor(state.ctrl, Filters(state.tau_f, state.Y_df), meas),
        )
        memory = _where((status == Status.OK) & (kind == 0), recorded, memory)
        return (state, memory, status, t_end, steps, dt), out

    dt_init = jnp.asarray(1e-4 * t1 if dt0 is None else dt0, dtype)
    # A run that starts beyond the bound is diverged at t = 0 (later states are checked by the
    # step-size controller after every accepted step).
    status0 = jnp.where(diverged(state0, divergence_bound), Status.DIVERGED, Status.OK).astype(jnp.int32)
    carry0 = (state0, memory0, status0, jnp.zeros((), dtype), jnp.zeros((), jnp.int32), dt_init)
    (state, memory, status, t_end, steps, _), outs = jax.lax.scan(segment, carry0, xs)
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
    )
