"""Recording policies: what the history stack does at each candidate instant of a run.

A stack is per-run state carried through the solve (``StackMemory``: a fixed capacity of slots,
which are recorded, their entries and instants). At each of the stack's candidate instants (its
``times``; the segmented solve ends a segment exactly there) the simulation forms the candidate
entry ``StackEntry(Y, U, rho)`` and hands it to the policy, which returns the new memory, its own
state and whether it recorded: whether to record, into which slot, and when to stop are the
policy's. A policy sees only the stack and the candidate; the law decides what the candidate is
(``AbstractController.record``).

- ``FixedInstants`` (the default, the paper's): every instant is recorded into its own slot
  (window and slot from the schedule; with ``Refresh``, the refreshed windows).
- ``SingularValueMax`` (Chowdhary and Johnson 2011): fill the empty slots, then replace the entry
  whose replacement by the candidate most increases ``lambda_min(sum Y_i^T Y_i)`` (the square of
  the history matrix's smallest singular value), if it increases it at all; optionally only
  candidates that differ enough from the last recorded one.
- ``ThresholdNovelty``: record a candidate whose regressor's smallest singular value, torque and
  distance to every stored regressor pass thresholds, into the next empty slot, until
  ``lambda_min(sum Y_i^T Y_i)`` reaches ``lambda_stop`` (then recording stops for good).
- ``SlidingWindow``: every candidate replaces the oldest entry: the stack holds the newest
  ``capacity`` instants (the refreshed window, online).
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from .. import _linalg as linalg
from .._types import Array, Bool, Float, Int, JointVector, ParamMatrix, Regressor, Scalar


class StackEntry(eqx.Module):
    """A candidate entry: regressor ``Y_i`` (n, p), torque ``U_i`` (n,) and bounding value ``rho_i``."""

    Y: Regressor
    U: JointVector
    rho: Scalar


def smallest_eigenvalue(A: ParamMatrix) -> Scalar:
    return linalg.eigvalsh(A)[0]


def information(Y: Float[Array, "N n p"], mask: Bool[Array, " N"]) -> ParamMatrix:
    """``sum_i Y_i^T Y_i`` over the masked entries."""
    return jnp.einsum("i,inp,inq->pq", mask.astype(Y.dtype), Y, Y)


class AbstractRecordingPolicy(eqx.Module):
    """What the stack does with a candidate. ``init(memory)``: the policy's own state (a pytree,
    default ``None``). ``update(memory, state, entry, t, window, slot)``: the new memory, the new
    state and whether the candidate was recorded; ``window``, ``slot`` are the schedule's for the
    instant (used by ``FixedInstants``). Pure and traceable, like a law's methods."""

    def init(self, memory):
        return None

    @abc.abstractmethod
    def update(self, memory, state, entry: StackEntry, t: Scalar, window: Int[Array, ""], slot: Int[Array, ""]):
        """Return ``(memory, state, recorded)``."""


class FixedInstants(AbstractRecordingPolicy):
    """Every instant into its own slot (the paper's stack; ``Refresh`` adds windows)."""

    def update(self, memory, state, entry, t, window, slot):
        return memory.record(window, slot, entry.U, entry.rho, entry.Y, t_i=t), state, jnp.bool_(True)


def _record_at(memory, slot, entry: StackEntry, t, record: Bool[Array, ""]):
    """``memory`` with ``entry`` in window 0's ``slot`` when ``record``, else unchanged."""
    new = memory.record(jnp.zeros((), jnp.int32), slot, entry.U, entry.rho, entry.Y, t_i=t)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(record, a, b), new, memory)


class SingularValueMax(AbstractRecordingPolicy):
    """Chowdhary and Johnson (2011)'s singular-value-maximizing selection, for matrix entries.

    A candidate is considered when ``novelty == 0`` or ``|Y - Y_last|_F^2 / |Y|_F^2 >= novelty``
    (``Y_last``: the entry recorded last). An empty slot takes it (the first empty one). A full
    stack replaces the slot ``j`` that maximises ``lambda_min(A - Y_j^T Y_j + Y^T Y)`` (first
    such ``j``), when that exceeds ``lambda_min(A)``; otherwise the stack is unchanged.
    State: the index of the slot recorded last (-1 before any)."""

    novelty: float = eqx.field(static=True, default=0.0)

    def init(self, memory):
        return jnp.full((), -1, jnp.int32)

    def update(self, memory, state, entry, t, window, slot):
        Y, recorded = memory.Y[0], memory.recorded[0]
        last = Y[jnp.maximum(state, 0)]
        change = jnp.sum((entry.Y - last) ** 2) / jnp.maximum(jnp.sum(entry.Y**2), jnp.finfo(Y.dtype).tiny)
        novel = (state < 0) | (change >= self.novelty) if self.novelty > 0 else jnp.bool_(True)
        full = jnp.all(recorded)
        A = information(Y, recorded)
        cand = entry.Y.T @ entry.Y
        swapped = jax.vmap(lambda Yj: smallest_eigenvalue(A - Yj.T @ Yj + cand))(Y)
        best = jnp.argmax(swapped).astype(jnp.int32)
        improves = swapped[best] > smallest_eigenvalue(A)
        target = jnp.where(full, best, jnp.argmin(recorded).astype(jnp.int32))
        record = novel & (~full | improves)
        return _record_at(memory, target, entry, t, record), jnp.where(record, target, state), record


class ThresholdNovelty(AbstractRecordingPolicy):
    """Record a candidate, into the next empty slot, when ``sigma_min(Y) >= sigma_min``,
    ``|U| >= torque_min`` and ``|Y - Y_j|_F >= distance_min`` for every stored ``Y_j``; stop for
    good once ``lambda_min(sum Y_i^T Y_i) >= lambda_stop`` (or the stack is full). ``sigma_min(Y)``
    is the smallest of the ``min(n, p)`` singular values. State: whether recording has stopped."""

    sigma_min: float = eqx.field(static=True, default=0.0)
    torque_min: float = eqx.field(static=True, default=0.0)
    distance_min: float = eqx.field(static=True, default=0.0)
    lambda_stop: float = eqx.field(static=True, default=float("inf"))

    def init(self, memory):
        return jnp.zeros((), bool)

    def update(self, memory, state, entry, t, window, slot):
        Y, recorded = memory.Y[0], memory.recorded[0]
        n, p = entry.Y.shape
        gram = entry.Y @ entry.Y.T if n <= p else entry.Y.T @ entry.Y
        sigma = jnp.sqrt(jnp.maximum(smallest_eigenvalue(gram), 0.0))
        distance = jnp.sqrt(jnp.sum((Y - entry.Y) ** 2, axis=(-2, -1)))
        far = jnp.all(jnp.where(recorded, distance >= self.distance_min, True))
        full = jnp.all(recorded)
        record = (~state & ~full & (sigma >= self.sigma_min) & (jnp.linalg.norm(entry.U) >= self.torque_min) & far)
        memory = _record_at(memory, jnp.argmin(recorded).astype(jnp.int32), entry, t, record)
        stop = state | (smallest_eigenvalue(information(memory.Y[0], memory.recorded[0])) >= self.lambda_stop)
        return memory, stop, record


class SlidingWindow(AbstractRecordingPolicy):
    """Every candidate replaces the oldest entry. State: how many were recorded."""

    def init(self, memory):
        return jnp.zeros((), jnp.int32)

    def update(self, memory, state, entry, t, window, slot):
        capacity = memory.recorded.shape[1]
        return _record_at(memory, state % capacity, entry, t, jnp.bool_(True)), state + 1, jnp.bool_(True)
