"""Checks for a user's own controller or desired trajectory, run once before any work.

A law written against ``clx.controllers.AbstractController`` (or a trajectory against
``clx.trajectories.AbstractTrajectory``) is built from its gains and every method the simulation
calls is traced once, abstractly, with the plant's shapes (``jax.eval_shape``: nothing is compiled
or run), exactly as a run calls it: an output-feedback law gets ``Measurement(q, dq=None)``, a law
without ``needs_regressor_rate`` gets ``Desired.dYd = None``, and the gains named in ``sampled``
are tracers, as they are when a Monte Carlo batch samples or sweeps them. Each problem raises a
``UserCodeError`` (a ``ValueError``) whose message starts with the source (``file.py:Name``) and
names the method and the problem.
"""

import inspect
from collections.abc import Callable, Iterable, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ..controllers._controller import AbstractController, Desired, Filters, Measurement, RecordEvent
from ..stacks._policy import StackEntry
from ._closed_loop import desired
from ..stacks._stack import CLTerm, StackMemory
from ..systems._system import AbstractSystem
from ..trajectories._trajectory import AbstractTrajectory


class UserCodeError(ValueError):
    """A user's controller or trajectory is refused. ``source``: ``file.py:Name``; ``problem``: why."""

    def __init__(self, source: str, problem: str):
        self.source = source
        self.problem = problem
        super().__init__(f"{source}: {problem}")


def describe_source(obj) -> str:
    """``path/to/file.py:Name`` of a class or function (of an instance: its class), or the
    module name where no file is known (a class defined in a notebook cell)."""
    target = obj if isinstance(obj, type) or inspect.isfunction(obj) else type(obj)
    try:
        where = inspect.getsourcefile(target)
    except (TypeError, OSError):
        where = None
    if where is None:  # a module imported without sys.modules: the file its methods were compiled from
        codes = [f.__code__ for f in ([target] if inspect.isfunction(target) else vars(target).values()) if inspect.isfunction(f)]
        where = codes[0].co_filename if codes else getattr(target, "__module__", "<unknown>")
    return f"{where}:{target.__qualname__}"


def accepted_parameters(obj: Callable) -> tuple[tuple[str, ...], bool]:
    """The keyword arguments a class or factory accepts, and whether it takes any (``**kwargs``)."""
    try:
        parameters = inspect.signature(obj).parameters.values()
    except (TypeError, ValueError):
        return (), True
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    names = tuple(p.name for p in parameters if p.kind in kinds)
    return names, any(p.kind == inspect.Parameter.VAR_KEYWORD for p in parameters)


def _as_value(value):
    """Lists from a config become float arrays (a user's field may have no converter)."""
    if isinstance(value, (list, tuple)):
        return jnp.asarray(value, dtype=jnp.result_type(float))
    return value


def _builder(obj, base: type, params: Mapping, source: str, what: str, inject: Mapping) -> Callable:
    """``build(traced_params) -> instance`` after the static checks (base class, abstract members,
    parameter names). ``inject``: arguments the caller supplies (``model``) when accepted."""
    kind = base.__name__
    public = f"clx.{'controllers' if base is AbstractController else 'trajectories'}.{kind}"
    if isinstance(obj, base):
        if params:
            raise UserCodeError(source, f"{what} given for an already-built {type(obj).__name__}; pass its class or a factory")
        _check_class(type(obj), base, source)
        return lambda traced: obj
    if isinstance(obj, type):
        if not issubclass(obj, base):
            bases = [b.__name__ for b in obj.__mro__[1:-1]]
            raise UserCodeError(source, f"{obj.__name__} is not a subclass of {public} (its bases: {bases or ['object']})")
        _check_class(obj, base, source)
    elif not callable(obj):
        raise UserCodeError(source, f"is a {type(obj).__name__}, neither a subclass of {public} nor a factory returning one")
    names, any_name = accepted_parameters(obj)
    unknown = sorted(set(params) - set(names)) if not any_name else []
    if unknown:
        accepted = sorted(set(names) - set(inject))
        raise UserCodeError(source, f"unknown {what} {unknown}; {getattr(obj, '__name__', 'it')} accepts {accepted}")
    extra = {k: v for k, v in inject.items() if k in names and k not in params}
    fixed = {k: _as_value(v) for k, v in params.items()}

    def build(traced: Mapping):
        kwargs = {**fixed, **traced, **extra}
        try:
            made = obj(**kwargs)
        except Exception as err:
            note = ""
            if traced:
                note = (f" (with {sorted(traced)} traced, as when they are sampled or swept: a sampled "
                        "value is a tracer, so skip concrete-value checks for tracers as clx's built-ins do)")
            raise UserCodeError(source, f"building it with {what} {_short(params)} failed{note}: {error_text(err)}") from err
        if not isinstance(made, base):
            raise UserCodeError(source, f"returned a {type(made).__name__}, not a {public}")
        if not isinstance(obj, type):
            _check_class(type(made), base, source)
        return made

    return build


def _check_class(cls: type, base: type, source: str) -> None:
    missing = sorted(getattr(cls, "__abstractmethods__", ()))
    if missing:
        raise UserCodeError(source, f"{cls.__name__} does not implement the abstract method(s) {missing} of {base.__name__}")
    fields = sorted(getattr(cls, "__abstractvars__", ()))
    if fields:
        raise UserCodeError(
            source,
            f"{cls.__name__} does not define the field(s) {fields} of {base.__name__} (every law has beta, the "
            "gain of the filters tau_f and Y_df, and k_theta, its concurrent-learning gain: 0 for a law without CL)",
        )
    if base is AbstractController and not isinstance(getattr(cls, "uses_velocity", None), bool):
        raise UserCodeError(
            source,
            f"{cls.__name__} must set the class variable uses_velocity: ClassVar[bool] = True (full state: it is "
            "given Measurement.dq) or False (output feedback: Measurement.dq is None)",
        )


def _short(params: Mapping) -> str:
    def text(v):
        shape = getattr(v, "shape", None)
        return f"array{tuple(shape)}" if shape else (r if len(r := repr(v)) <= 40 else r[:37] + "...")

    return "{" + ", ".join(f"{k}: {text(v)}" for k, v in params.items()) + "}"


def error_text(err: Exception) -> str:
    text = str(err).strip().splitlines()  # the first line: JAX appends notes on its traceback
    return f"{type(err).__name__}: {text[0] if text else ''}"


def _shape(x) -> tuple[int, ...] | None:
    return tuple(x.shape) if hasattr(x, "shape") else None


def _call(source: str, method: str, fn: Callable, *variants: tuple[str, Callable]):
    """``fn()``; on failure, retry each ``(what it reads, fn with that input given)``: if one runs,
    the law reads an input the simulation does not give it."""
    try:
        return fn()
    except UserCodeError:
        raise
    except Exception as err:
        for reads, retry in variants:
            try:
                retry()
            except Exception:
                continue
            raise UserCodeError(source, f"{method} {reads}") from err
        raise UserCodeError(source, f"{method} fails on inputs of the plant's shapes: {error_text(err)}") from err


def _describe_tree(tree) -> str:
    return str(jtu.tree_map(lambda x: _shape(x), tree))


def check_user_controller(
    obj,
    gains: Mapping | None = None,
    system: AbstractSystem | None = None,
    trajectory: AbstractTrajectory | None = None,
    *,
    sampled: Iterable[str] = (),
    source: str | None = None,
) -> AbstractController:
    """Build a user's law from ``gains`` and check it against the plant; return the controller.

    ``obj``: an ``AbstractController`` subclass, a factory returning an instance, or an instance
    (then ``gains`` must be empty). ``gains``: keyword arguments (unknown names are refused, the
    accepted ones listed); a class with ``needs_model = True`` is given ``model=system`` unless
    ``gains`` has one. ``sampled``: gain names a batch samples or sweeps; the law is then also
    built with those gains traced. Without ``system`` only the static checks run (base class,
    abstract members, ``uses_velocity``, gain names, construction). With it (and ``trajectory``),
    every method is traced at the plant's ``(n, p)``: ``check_dims``, ``init``, ``theta_hat``
    (shape ``(p,)``), ``control`` (``(tau (n,), d state/dt)`` with the state's structure and
    shapes), ``record_value`` (scalar), ``record_regressor`` (``None`` or ``(n, p)``),
    ``error_vector`` (a vector), ``kappa`` (scalar, ``m1``, ``m2`` traced), the filters'
    ``beta``; an output-feedback law (``uses_velocity = False``) that reads ``Measurement.dq``
    and a law that reads ``Desired.dYd`` without ``needs_regressor_rate`` are refused by name.
    """
    gains = dict(gains or {})
    source = source or describe_source(obj)
    inject = {"model": system} if system is not None and getattr(obj, "needs_model", False) else {}
    build = _builder(obj, AbstractController, gains, source, "gain(s)", inject)
    controller = build({})
    if system is None:
        return controller
    if trajectory is None:
        raise ValueError("check_user_controller: a trajectory is needed to check a law against a system")
    n, p = system.n, system.p
    try:
        controller.check_dims(n, p)
    except Exception as err:
        raise UserCodeError(source, f"check_dims(n={n}, p={p}) refuses the gains: {error_text(err)}") from err
    traced = {k: _as_value(gains[k]) for k in sampled if k in gains}
    unknown = sorted(set(sampled) - set(gains))
    if unknown:
        raise UserCodeError(source, f"sampled gain(s) {unknown} are not among the gains given {sorted(gains)}")

    def dry_run(traced, m1, m2):
        ctrl = build(traced) if traced else controller
        _trace_controller(ctrl, system, trajectory, m1, m2, source)

    jax.eval_shape(dry_run, traced, 1.0, 2.0)
    return controller


def _trace_recording(ctrl, state, source, meas, meas_dq, des, filters, n, p, reads_dq) -> None:
    """``record`` and ``after_record`` at a stack instant, with the event the simulation forms."""
    dtype = filters.tau_f.dtype
    accel = ctrl.uses_acceleration
    memory = StackMemory.empty(jnp.zeros((1, 2, n, p), dtype), with_times=True)

    def event(m):
        return RecordEvent(t=jnp.zeros((), dtype), meas=m, des=des, tau=filters.tau_f, filters=filters,
                           ddq=filters.tau_f if accel else None, Y_measured=filters.Y_df if accel else None,
                           memory=memory)

    retry = [(reads_dq, lambda: ctrl.record(state, event(meas_dq)))] if meas.dq is None else []
    if not accel:
        retry.append(("reads RecordEvent.ddq or Y_measured, but the law has uses_acceleration = False (then both are "
                      "None). Set uses_acceleration = True to be given the measured acceleration",
                      lambda: ctrl.record(state, eqx.tree_at(lambda e: (e.ddq, e.Y_measured), event(meas),
                                                             (filters.tau_f, filters.Y_df),
                                                             is_leaf=lambda x: x is None))))
    entry = _call(source, "record", lambda: ctrl.record(state, event(meas)), *retry)
    if not isinstance(entry, StackEntry):
        raise UserCodeError(source, f"record returns {type(entry).__name__}, expected clx.stacks.StackEntry(Y, U, rho)")
    shapes = dict(Y=(n, p), U=(n,), rho=())
    for field, shape in shapes.items():
        value = getattr(entry, field)
        if not (value is None and field == "Y") and _shape(value) != shape:
            raise UserCodeError(source, f"record returns StackEntry.{field} of shape {_shape(value)}, expected {shape}"
                                        + (" or None" if field == "Y" else ""))
    after = _call(source, "after_record", lambda: ctrl.after_record(state, event(meas), jnp.bool_(True)))
    if jtu.tree_structure(after) != jtu.tree_structure(state) or jtu.tree_leaves(
        jtu.tree_map(_shape, after)
    ) != jtu.tree_leaves(jtu.tree_map(_shape, state)):
        raise UserCodeError(source, f"after_record returns {_describe_tree(after)}, which does not match the state "
                                    f"from init {_describe_tree(state)}")


def _trace_controller(ctrl: AbstractController, system, trajectory, m1, m2, source: str) -> None:
    n, p = system.n, system.p
    dtype = jnp.result_type(float)
    name = type(ctrl).__name__
    ofb, rate = not ctrl.uses_velocity, ctrl.needs_regressor_rate
    try:
        des = desired(system, trajectory, 0.0, rate)
    except Exception as err:
        raise UserCodeError(source, f"the desired signals cannot be formed with this trajectory: {error_text(err)}") from err
    des_rate = Desired(des.qd, des.dqd, des.ddqd, des.Yd, jnp.zeros((n, p), dtype)) if not rate else des
    q, dq = des.qd + 0.1, jnp.zeros((n,), dtype)
    meas = Measurement(q=q, dq=None if ofb else dq)
    meas_dq = Measurement(q=q, dq=dq)
    theta0 = jnp.zeros((p,), dtype)
    filters = Filters(tau_f=jnp.zeros((n,), dtype), Y_df=jnp.zeros((n, p), dtype))
    zero = jnp.zeros((), dtype)
    cl = CLTerm(A=jnp.zeros((p, p), dtype), b=jnp.zeros((p,), dtype), size=1, lambda_d=zero, rho_bar=zero)
    reads_dq = (
        "reads Measurement.dq, but the law has uses_velocity = False: an output-feedback law is given "
        "Measurement(q, dq=None). Set uses_velocity = True for a full-state law"
    )
    reads_dyd = (
        "reads Desired.dYd, but the law has needs_regressor_rate = False (then dYd is None). Set "
        "needs_regressor_rate = True to be given d/dt Y_d"
    )

    def variants(call):
        """Retries of ``call(meas, des)`` with the velocity / the regressor rate given."""
        out = []
        if ofb:
            out.append((reads_dq, lambda: call(meas_dq, des)))
        if not rate:
            out.append((reads_dyd, lambda: call(meas, des_rate)))
        return out

    def traced(method, call):
        return _call(source, method, lambda: call(meas, des), *variants(call))

    state = traced("init", lambda m, d: ctrl.init(m, d, theta0))
    th = traced("theta_hat", lambda m, d: ctrl.theta_hat(state, m, d))
    if _shape(th) != (p,):
        raise UserCodeError(source, f"theta_hat returns shape {_shape(th)}, expected ({p},) (p = {p} parameters)")
    out = traced("control", lambda m, d: ctrl.control(zero, state, m, d, filters, cl))
    if not (isinstance(out, tuple) and len(out) == 2):
        raise UserCodeError(source, f"control must return a pair (tau, d state/dt), got {type(out).__name__}")
    tau, d_state = out
    if _shape(tau) != (n,):
        raise UserCodeError(source, f"control returns tau of shape {_shape(tau)}, expected ({n},) (n = {n} joints)")
    if jtu.tree_structure(d_state) != jtu.tree_structure(state) or jtu.tree_leaves(
        jtu.tree_map(_shape, d_state)
    ) != jtu.tree_leaves(jtu.tree_map(_shape, state)):
        raise UserCodeError(
            source,
            f"control returns d state/dt {_describe_tree(d_state)}, which does not match the state from init "
            f"{_describe_tree(state)} (same structure and shapes needed)",
        )
    # At a recording instant the simulation forms the desired signals without d/dt Y_d.
    des_plain = Desired(des.qd, des.dqd, des.ddqd, des.Yd, None)
    value = _call(
        source,
        "record_value",
        lambda: ctrl.record_value(meas, des_plain),
        *([(reads_dq, lambda: ctrl.record_value(meas_dq, des_plain))] if ofb else []),
        ("reads Desired.dYd, which it is never given (None at the recording instants)",
         lambda: ctrl.record_value(meas, des_rate)),
    )
    if _shape(value) != ():
        raise UserCodeError(source, f"record_value returns shape {_shape(value)}, expected a scalar")
    Y_i = _call(
        source,
        "record_regressor",
        lambda: ctrl.record_regressor(state, filters, meas),
        *([(reads_dq, lambda: ctrl.record_regressor(state, filters, meas_dq))] if ofb else []),
    )
    if Y_i is not None and _shape(Y_i) != (n, p):
        raise UserCodeError(source, f"record_regressor returns shape {_shape(Y_i)}, expected None or ({n}, {p})")
    _trace_recording(ctrl, state, source, meas, meas_dq, des, filters, n, p, reads_dq)
    err_vec = _call(source, "error_vector", lambda: ctrl.error_vector(state, q, dq, des, system.theta))
    if len(_shape(err_vec) or ()) != 1:
        raise UserCodeError(source, f"error_vector returns shape {_shape(err_vec)}, expected a vector")
    try:
        kappa = ctrl.kappa(m1, m2, n, p)
    except NotImplementedError:  # a law without such a constant: its certified rate is NaN
        kappa = zero
    except Exception as err:
        raise UserCodeError(source, f"kappa fails with traced m1, m2: {error_text(err)}") from err
    if jnp.shape(kappa) != ():
        raise UserCodeError(source, f"kappa returns shape {jnp.shape(kappa)}, expected a scalar")
    try:
        beta = ctrl.filter_gain()
        fits = jnp.broadcast_shapes(jnp.shape(beta), (n,)) == (n,) and jnp.broadcast_shapes(
            jnp.shape(beta), (n, p)) == (n, p)
    except ValueError:
        fits = False
    if not fits:
        raise UserCodeError(
            source, f"{name}.filter_gain() has shape {jnp.shape(beta)}; the filters tau_f' = beta (tau - tau_f) and "
            f"Y_df' = beta (Y_d - Y_df) need a scalar"
        )
    if jnp.shape(ctrl.k_theta) != ():
        raise UserCodeError(source, f"{name}.k_theta has shape {jnp.shape(ctrl.k_theta)}, expected a scalar")


def check_user_trajectory(
    obj,
    params: Mapping | None = None,
    system: AbstractSystem | None = None,
    *,
    sampled: Iterable[str] = (),
    source: str | None = None,
) -> AbstractTrajectory:
    """Build a user's trajectory from ``params`` and check it against the plant; return it.

    ``obj``: an ``AbstractTrajectory`` subclass, a factory returning one, or an instance (then
    ``params`` must be empty). Unknown parameter names are refused, the accepted ones listed.
    With ``system``: ``position(t)`` must have shape ``(n,)`` and be differentiable three times
    by ``jax.jvp`` (the output-feedback laws need ``q_d'''``), and the desired regressor
    ``Y_d(q_d, q_d', q_d'')`` must form. ``sampled``: parameter names that are traced in a batch.
    """
    params = dict(params or {})
    source = source or describe_source(obj)
    build = _builder(obj, AbstractTrajectory, params, source, "parameter(s)", {})
    trajectory = build({})
    if system is None:
        return trajectory
    unknown = sorted(set(sampled) - set(params))
    if unknown:
        raise UserCodeError(source, f"sampled parameter(s) {unknown} are not among the parameters given {sorted(params)}")
    traced = {k: _as_value(params[k]) for k in sampled}
    n = system.n

    def dry_run(traced):
        traj = build(traced) if traced else trajectory
        t = jnp.zeros((), jnp.result_type(float))
        qd = _call(source, "position", lambda: traj.position(t))
        if _shape(qd) != (n,):
            raise UserCodeError(source, f"position(t) returns shape {_shape(qd)}, expected ({n},) (n = {n} joints)")
        derivs = _call(source, "derivatives(t, 3) (position must be differentiable by jax.jvp: use jax.numpy)",
                       lambda: traj.derivatives(t, 3))
        shapes = [_shape(d) for d in derivs]
        if len(derivs) != 4 or any(s != (n,) for s in shapes):
            raise UserCodeError(source, f"derivatives(t, 3) returns shapes {shapes}, expected four of ({n},)")
        _call(source, "the desired regressor Y_d(q_d, q_d', q_d'') and its rate",
              lambda: desired(system, traj, t, True))

    jax.eval_shape(dry_run, traced)
    return trajectory
