"""The concurrent-learning history stack and the regressor filter ``Y_df' = beta (Y_d - Y_df)``.

The stack's regressors ``Y_i = Y_df(t_i)`` depend on the desired trajectory alone, so they are
computed before the run (``stack_regressors``). The torques ``U_i = tau_f(t_i)`` are recorded by
the simulation when it reaches ``t_i`` (it integrates in segments between the instants).
"""

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from .. import _linalg as linalg
from ._policy import AbstractRecordingPolicy, FixedInstants
from .._misc import as_float_array, errors_as_nan, is_concrete, spectral_norm
from .._caches import BoundedCache
from .._types import Array, Bool, Float, Int, ParamMatrix, ParamVector, Scalar


class Refresh(eqx.Module):
    """Labelled extension (not in the paper): every ``period`` seconds a new window of the N
    instants, shifted by the period, is recorded; it replaces the active window once complete."""

    period: float = eqx.field(static=True, converter=float)

    def __check_init__(self):
        if not (float(self.period) > 0):
            raise ValueError(f"Refresh.period must be positive, got {self.period}")


class Stack(eqx.Module):
    """Recording instants ``t_1 < ... < t_N``, chosen before the run.

    ``refresh=None`` is the paper's fixed stack (the default); ``refresh=Refresh(period=T)``
    re-records the instants shifted by each period and swaps the new window in when complete.

    ``policy``: a recording policy (``clx.stacks.SingularValueMax()``, ...; ``_policy.py``) makes
    ``times`` the *candidate* instants and the stack ``capacity`` slots of per-run state that the
    policy fills while the run goes (``None`` or ``FixedInstants()``: every instant recorded,
    the paper's stack, bit for bit).
    """

    times: Float[Array, " N"] = eqx.field(converter=as_float_array)
    refresh: Refresh | None = None
    policy: AbstractRecordingPolicy | None = None
    capacity: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if jnp.ndim(self.times) != 1 or self.times.shape[0] < 1:
            raise ValueError(f"Stack.times must be a non-empty vector, got shape {jnp.shape(self.times)}")
        if is_concrete(self.times):
            t = np.asarray(self.times)
            if not np.all(t > 0):
                raise ValueError(f"Stack.times must be > 0 (tau_f(0) = Y_df(0) = 0 carry no information), got {t.tolist()}")
            if not np.all(np.diff(t) > 0):
                raise ValueError(f"Stack.times must be strictly increasing, got {t.tolist()}")
        if self.online:
            if self.capacity is None or int(self.capacity) < 1:
                raise ValueError(f"a stack with the policy {type(self.policy).__name__} needs capacity >= 1 (its slots), "
                                 f"got {self.capacity}")
            if self.refresh is not None:
                raise ValueError("refresh is the fixed-instant stack's windows; an online policy chooses its own "
                                 "entries (SlidingWindow keeps the newest ones)")
        elif self.capacity is not None:
            raise ValueError("capacity is for a stack with an online recording policy (policy=...)")
        if self.refresh is not None:
            if not is_concrete(self.times):
                raise ValueError("a refreshed stack needs concrete (non-traced) Stack.times")
            if float(self.refresh.period) <= float(self.times[-1] - self.times[0]):
                raise ValueError(
                    f"Refresh.period ({self.refresh.period}) must exceed the window's span "
                    f"({float(self.times[-1] - self.times[0])}) so windows do not overlap"
                )

    @property
    def size(self) -> int:
        return self.times.shape[0]

    @property
    def online(self) -> bool:
        """Whether a policy chooses the entries while the run goes (anything but fixed instants)."""
        return self.policy is not None and not isinstance(self.policy, FixedInstants)

    @property
    def slots(self) -> int:
        """Entries the run's memory holds: ``capacity`` online, else one per instant."""
        return int(self.capacity) if self.online else self.size

    @property
    def recording_policy(self) -> AbstractRecordingPolicy:
        return FixedInstants() if self.policy is None else self.policy

    def num_windows(self, t1: float) -> int:
        """Windows that start before ``t1`` (1 for a fixed stack). Needs concrete times."""
        if self.refresh is None:
            return 1
        first = float(np.asarray(self.times)[0])  # np: concrete even inside an outer jit/vmap trace
        return max(1, int(np.floor((t1 - first) / float(self.refresh.period))) + 1)

    def window_shifts(self, num_windows: int) -> np.ndarray:
        """``k T`` for the first ``num_windows`` windows, in float64 on the host (``(1,)`` zeros for
        a fixed stack)."""
        if self.refresh is None:
            return np.zeros(1)
        return float(self.refresh.period) * np.arange(num_windows, dtype=np.float64)

    def host_window_times(self, num_windows: int) -> np.ndarray:
        """``window_times`` computed on the host, for concrete times: numpy's single float64
        addition per instant, the same value the traced program computes."""
        times = np.asarray(self.times)
        return times[None, :] + self.window_shifts(num_windows).astype(times.dtype)[:, None]

    def window_times(self, num_windows: int) -> Float[Array, "W N"]:
        """Recording instants of the first ``num_windows`` windows: ``t_i + k T``.

        The shifts ``k T`` are host constants, so inside a traced program each instant is a single
        addition, rounded the same in every fusion that reads it and equal to the host's
        ``schedule``. (Computed there as ``t_i + T * k``, XLA contracted the product into an FMA in
        some fusions and not in others: the stack filter's last save time then exceeded its own
        end time, and its solve returned NaN.)
        """
        if self.refresh is None:
            return self.times[None, :]
        shifts = jnp.asarray(self.window_shifts(num_windows), self.times.dtype)
        return self.times[None, :] + shifts[:, None]


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Static description of the run's segments (hashable, built on the host before tracing).

    Segment ``j`` ends at recording ``j``: the flattened window-time ``index[j]``, i.e. slot
    ``slot[j]`` of window ``window[j]``; the last segment ends at ``t1`` and records nothing.
    """

    num_windows: int
    size: int
    index: tuple[int, ...]

    @property
    def n_segments(self) -> int:
        return len(self.index) + 1

    @property
    def window(self) -> np.ndarray:
        return np.array([i // self.size for i in self.index] + [0], np.int32)

    @property
    def slot(self) -> np.ndarray:
        return np.array([i % self.size for i in self.index] + [0], np.int32)

    def boundaries(self, stack: Stack, t1: float) -> Float[Array, " K1"]:
        times = stack.window_times(self.num_windows).reshape(-1)[np.array(self.index, dtype=np.int32)]
        xp = np if is_concrete(times) else jnp
        times = xp.asarray(times)
        return xp.concatenate([xp.zeros((1,), times.dtype), times, xp.full((1,), t1, times.dtype)])


def schedule(stack: Stack, t1: float) -> Schedule:
    """Which instants are recorded in a run to ``t1``: those strictly before it.

    Instants at or after ``t1`` are never recorded. With a fixed stack whose times are traced
    (a vmap over recording instants), all N instants are assumed to lie before ``t1``.
    """
    W, N = stack.num_windows(t1), stack.size
    if is_concrete(stack.times):
        flat = stack.host_window_times(W).reshape(-1)
        index = tuple(int(i) for i in np.flatnonzero(flat < t1))
    else:
        index = tuple(range(N))
    return Schedule(num_windows=W, size=N, index=index)


def segments(sched: Schedule, stack: Stack, t1: float, ts: Float[Array, " T"]):
    """The run's segments in time order, as ``simulate`` integrates them.

    The recording instants, the save times ``ts`` and ``t1`` are merged (stable: at equal times a
    recording ends first); segment ``j`` runs from the previous boundary to ``tb[j]`` and ends with
    a recording (``kind`` 0, into ``window``/``slot``), a save (1) or ``t1`` (2). Equal boundaries
    give zero-length segments, which the solver skips (no step). Returns
    ``((ta, tb, kind, window, slot), save_segment)``, where ``save_segment[k]`` is the segment
    that ends at ``ts[k]``.
    """
    dtype = ts.dtype
    rec_times = sched.boundaries(stack, t1)[1:-1]
    # Concrete instants and save times are ordered on the host: in a program whose inputs are
    # constants XLA folds the sort at compile time (~1 s for 122 boundaries, with a warning on stderr).
    xp = np if is_concrete(rec_times) and is_concrete(ts) else jnp
    rec_times, ts = xp.asarray(rec_times).astype(dtype), xp.asarray(ts)
    R, T = rec_times.shape[0], ts.shape[0]
    times = xp.concatenate([rec_times, ts, xp.full((1,), t1, dtype)])
    order = np.argsort(times, kind="stable") if xp is np else jnp.argsort(times, stable=True)
    position = xp.argsort(order)  # where each boundary landed in time order (order is a permutation)
    kind = xp.concatenate([xp.zeros(R, np.int32), xp.ones(T, np.int32), xp.full((1,), 2, np.int32)])
    window = xp.concatenate([xp.asarray(sched.window[:-1]), xp.zeros(T + 1, np.int32)])
    slot = xp.concatenate([xp.asarray(sched.slot[:-1]), xp.zeros(T + 1, np.int32)])
    tb = times[order]
    ta = xp.concatenate([xp.zeros((1,), dtype), tb[:-1]])
    return (ta, tb, kind[order], window[order], slot[order]), position[R : R + T]


def _regressor_filter_field(t, Ydf, args):
    system, trajectory, beta = args
    qd, dqd, ddqd = trajectory.derivatives(t, 2)
    return beta * (system.regressor(qd, dqd, ddqd) - Ydf)


def filtered_desired_regressor(system, trajectory, beta, ts, *, rtol=1e-10, atol=1e-12, max_steps=100_000):
    """``Y_df(t)`` at times ``ts`` (increasing, >= 0), from ``Y_df' = beta (Y_d - Y_df)``, ``Y_df(0) = 0``.

    When its inputs are known at trace time (``filter_inputs_known``: a fixed ``beta``, trajectory
    and instants, as in every experiment), the filter is solved at once by a compiled program of
    its own, kept for later calls, and a traced caller receives the values as a constant: one
    diffeqsolve less to trace and compile in each batch program."""
    if filter_inputs_known(system, trajectory, beta, ts):
        return _known_filter(_theta_free(system), trajectory, beta, ts, rtol, atol, max_steps)
    ts = jnp.asarray(ts, dtype=jnp.result_type(float))
    return _solve_filter(system, trajectory, jnp.asarray(beta, ts.dtype), ts, rtol, atol, max_steps)


def filter_inputs_known(system, trajectory, beta, ts) -> bool:
    """Whether ``Y_df`` at ``ts`` is known at trace time: every input of the filter but ``theta``
    (which the regressor does not read) is a concrete value."""
    return all(is_concrete(x) for x in jtu.tree_leaves((_theta_free(system), trajectory, beta, ts)))


def _theta_free(system):
    return eqx.tree_at(lambda s: s.theta, system, replace=np.zeros(system.p))


def _solve_filter(system, trajectory, beta, ts, rtol, atol, max_steps):
    y0 = jnp.zeros((system.n, system.p), ts.dtype)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_regressor_filter_field),
        diffrax.Tsit5(),
        0.0,
        ts[-1],
        None,
        y0,
        args=(system, trajectory, beta),
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=max_steps,
    )
    return sol.ys


_KNOWN_FILTERS = BoundedCache("compiled filter programs by structure and shapes", 8)


def _known_filter(system, trajectory, beta, ts, rtol, atol, max_steps):
    """The filter on concrete inputs, by an ahead-of-time compiled program: a ``Compiled`` call
    runs at once even inside another trace (a ``jax.jit`` call there would be staged into it)."""
    dtype = jnp.result_type(float)
    dynamic, static = eqx.partition(
        (system, trajectory, np.asarray(beta, dtype), np.asarray(ts, dtype)), eqx.is_array
    )
    leaves, treedef = jtu.tree_flatten(dynamic)
    key = (static, treedef, tuple((np.shape(x), np.dtype(x.dtype)) for x in leaves), rtol, atol, max_steps)
    try:
        compiled = _KNOWN_FILTERS.get(key)
    except TypeError:  # an unhashable static field: compiled for this call only
        key, compiled = None, None
    if compiled is None:
        def solve(d):
            return _solve_filter(*eqx.combine(d, static), rtol, atol, max_steps)

        with errors_as_nan():  # as inside a run's program (clx._misc.errors_as_nan)
            compiled = jax.jit(solve).lower(dynamic).compile()
        if key is not None:
            _KNOWN_FILTERS.put(key, compiled)
    return compiled(dynamic)


def stack_regressors(system, trajectory, stack: Stack, beta, num_windows: int = 1) -> Float[Array, "W N n p"]:
    """The stack's ``Y_i = Y_df(t_i)`` for every window, computed before the run."""
    if filter_inputs_known(system, trajectory, beta, stack.times):  # instants on the host, as ``schedule``'s
        wt = stack.host_window_times(num_windows)
    else:
        wt = stack.window_times(num_windows)
    Y = filtered_desired_regressor(system, trajectory, beta, wt.reshape(-1))
    return Y.reshape(wt.shape + (system.n, system.p))


def information_matrix(Y: Float[Array, "N n p"], mask: Bool[Array, " N"] | None = None) -> ParamMatrix:
    """``sum_i Y_i^T Y_i`` over the (masked) entries."""
    w = jnp.ones(Y.shape[0], Y.dtype) if mask is None else mask.astype(Y.dtype)
    return jnp.einsum("i,inp,inq->pq", w, Y, Y)


def lambda_min(Y: Float[Array, "N n p"], mask: Bool[Array, " N"] | None = None) -> Scalar:
    """``lambda_min(sum_i Y_i^T Y_i)`` over the (masked) entries: positive iff they identify all
    parameters."""
    return linalg.eigvalsh(information_matrix(Y, mask))[0]


def rank_deficient(Y: Float[Array, "N n p"], mask: Bool[Array, " N"] | None = None) -> Bool[Array, ""]:
    """Whether ``sum_i Y_i^T Y_i`` over the (masked) entries is numerically singular: its smallest
    eigenvalue is at most ``p eps lambda_max`` (numpy's ``matrix_rank`` tolerance), so the entries
    do not identify every parameter. ``Solution``'s ``rank_deficient(sol.stack_Y[0],
    sol.stack_recorded[0])`` asks it of what a run recorded."""
    eig = linalg.eigvalsh(information_matrix(Y, mask))
    p = Y.shape[-1]
    return eig[0] <= p * jnp.finfo(eig.dtype).eps * jnp.maximum(eig[-1], 0.0)


def _recorded_before(stack: Stack, t1: float | None):
    """Mask of the first window's instants that a run to ``t1`` records (all when ``t1`` is None)."""
    if t1 is None:
        return None
    return jnp.asarray(np.asarray(stack.times) < float(t1))


def stack_lambda_min(system, trajectory, stack: Stack, beta, t1: float | None = None) -> Scalar:
    """``lambda_min`` of the (first window of the) stack, known before any run. With ``t1``, over
    the instants before ``t1`` only: a run never records the others."""
    Y = filtered_desired_regressor(system, trajectory, beta, stack.times)
    return lambda_min(Y, _recorded_before(stack, t1))


def stack_rank_deficient(system, trajectory, stack: Stack, beta, t1: float | None = None) -> bool:
    """Whether the first window's instants (those before ``t1``, when given) leave
    ``sum Y_i^T Y_i`` singular (``rank_deficient``): known before the run, for a config to warn on."""
    Y = filtered_desired_regressor(system, trajectory, beta, stack.times)
    return bool(rank_deficient(Y, _recorded_before(stack, t1)))


class StackMemory(eqx.Module):
    """The stack as the run sees it: regressors ``Y`` (W, N, n, p), recorded torques ``U``
    (W, N, n), the bounding value at each instant and which entries are recorded.

    ``Y`` starts as the offline desired-state regressors; a controller whose stack uses
    measured states (integral-CL baseline) overwrites its entries when they are recorded.
    """

    Y: Float[Array, "W N n p"]
    U: Float[Array, "W N n"]
    rho: Float[Array, "W N"]
    recorded: Bool[Array, "W N"]
    times: Float[Array, "W N"] | None = None  # each entry's instant (kept when the memory starts with it)

    @staticmethod
    def empty(Y: Float[Array, "W N n p"], with_times: bool = False) -> "StackMemory":
        W, N, n, _ = Y.shape
        return StackMemory(
            Y=Y, U=jnp.zeros((W, N, n), Y.dtype), rho=jnp.zeros((W, N), Y.dtype), recorded=jnp.zeros((W, N), bool),
            times=jnp.full((W, N), jnp.nan, Y.dtype) if with_times else None,
        )

    def record(self, window: Int[Array, ""], slot: Int[Array, ""], U_i, rho_i, Y_i=None, t_i=None) -> "StackMemory":
        Y = self.Y if Y_i is None else self.Y.at[window, slot].set(Y_i)
        times = self.times if self.times is None or t_i is None else self.times.at[window, slot].set(t_i)
        return StackMemory(
            Y=Y,
            U=self.U.at[window, slot].set(U_i),
            rho=self.rho.at[window, slot].set(rho_i),
            recorded=self.recorded.at[window, slot].set(True),
            times=times,
        )

    def active_window(self) -> Int[Array, ""]:
        """The newest complete window; window 0 (partially recorded) until it completes."""
        complete = jnp.sum(jnp.all(self.recorded, axis=1))
        return jnp.maximum(complete - 1, 0)


class CLTerm(eqx.Module):
    """The concurrent-learning sum in closed form: ``sum_i Y_i^T (U_i - Y_i th) = b - A th``."""

    A: ParamMatrix
    b: ParamVector
    size: int = eqx.field(static=True)  # N of the paper
    lambda_d: Scalar  # max_i |Y_i| (spectral norm) over the active window
    rho_bar: Scalar  # max of the recorded bounding values over the active window

    @staticmethod
    def from_memory(memory: StackMemory) -> "CLTerm":
        a = memory.active_window()
        Ya, Ua, mask = memory.Y[a], memory.U[a], memory.recorded[a]
        w = mask.astype(Ya.dtype)
        A = jnp.einsum("i,inp,inq->pq", w, Ya, Ya)
        b = jnp.einsum("i,inp,in->p", w, Ya, Ua)
        lambda_d = jnp.max(spectral_norm(Ya))
        rho_bar = jnp.max(jnp.where(mask, memory.rho[a], 0.0))
        return CLTerm(A=A, b=b, size=Ya.shape[0], lambda_d=lambda_d, rho_bar=rho_bar)

    def __call__(self, theta_hat: ParamVector) -> ParamVector:
        return self.b - self.A @ theta_hat
