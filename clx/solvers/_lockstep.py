"""Lock-step batches: under ``jax.vmap`` every run of a batch takes the same steps, so the time,
the desired trajectory and its regressor are computed once per stage for the whole batch, and the
adaptive loop's control (error norm, accept/reject, next step) runs once per step, not per run.

Each run keeps its own state and its own inner solver step (``jax.vmap`` of it). The step size is
chosen from the largest error ratio over the batch's live runs, so every run meets the tolerance
and a run's result differs from its own single run by the tolerance (the guarantee ``vmap of N ==
N single runs`` of the default mode is given up for speed). A run is live until it diverges: its
error is then left out of the step choice and its state at the first accepted step past the bound
is kept, as in a single run. A segment in which the batch runs out of steps is solved again run
by run (the default mode), so only the runs that need more steps are flagged.

The batched call is a ``jax.custom_batching.custom_vmap`` rule around one run's segment solve:
``jax.vmap`` of ``clx.simulate`` gets it with no other change, and the unbatched call is the
default run. ``jit`` and ``grad`` compose (the gradient is the default mode's to the tolerance:
``tests/test_lockstep.py``)."""

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._stepsize import diverged
from .._types import Array, Bool, Scalar


def batch_rms_max(tree) -> Scalar:
    """The largest per-run RMS norm of a batched pytree (every leaf has the runs on axis 0)."""
    leaves = jtu.tree_leaves(tree)
    squares = sum(jnp.sum((x * x).reshape(x.shape[0], -1), axis=1) for x in leaves)
    size = sum(x[0].size for x in leaves)
    return jnp.sqrt(jnp.max(squares) / size)


def _select(mask: Bool[Array, " N"], a, b):
    return jtu.tree_map(lambda x, y: jnp.where(mask.reshape((-1,) + (1,) * (x.ndim - 1)), x, y), a, b)


class Lockstep(diffrax.AbstractAdaptiveSolver):
    """One step of ``inner`` for every run of a batch at a shared ``(t0, t1)``.

    ``args`` of the solve: ``(live, run_args)``; ``live`` marks the runs that take part in the step
    choice, ``run_args`` has the runs on axis 0 of the leaves that ``args_axes`` marks ``0`` (a
    pytree of ``0`` / ``None`` with ``run_args``' structure) and is passed whole to the others.
    ``full_args(run_args_of_one_run)`` makes the inner solver's ``args``. The state's leaves have
    the runs on axis 0. Solver state: the inner one per run, and for each run whether, when and
    where it first crossed ``bound``."""

    inner: diffrax.AbstractSolver
    term: diffrax.AbstractTerm
    args_axes: object = eqx.field(static=True)
    full_args: Callable = eqx.field(static=True)
    bound: float = eqx.field(static=True)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return self.inner.order(terms)

    def error_order(self, terms):
        return self.inner.error_order(terms)

    def batched_term(self) -> diffrax.ODETerm:
        """The solve's term (what diffrax checks and what dense output would use): the runs' rates."""

        def vf(t, y, args):
            return self.func(None, t, y, args)

        return diffrax.ODETerm(vf)

    def init(self, terms, t0, t1, y0, args):
        live, run_args = args
        inner = jax.vmap(
            lambda y, a: self.inner.init(self.term, t0, t1, y, self.full_args(a)), in_axes=(0, self.args_axes)
        )(y0, run_args)
        crossed = jnp.zeros(live.shape, bool)
        return inner, crossed, jnp.full(live.shape, t0), y0

    def func(self, terms, t0, y0, args):
        _, run_args = args
        return jax.vmap(lambda y, a: self.inner.func(self.term, t0, y, self.full_args(a)), in_axes=(0, self.args_axes))(
            y0, run_args
        )

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        live, run_args = args
        inner_state, crossed, t_cross, y_cross = solver_state

        def one(y, a, s):
            return self.inner.step(self.term, t0, t1, y, self.full_args(a), s, made_jump)

        y1, y_error, _, inner_state, _ = jax.vmap(one, in_axes=(0, self.args_axes, 0))(y0, run_args, inner_state)
        # y0 was accepted: a run whose accepted state is past the bound has diverged there.
        now = live & ~crossed & jax.vmap(lambda y: diverged(y, self.bound))(y0)
        t_cross = jnp.where(now, t0, t_cross)
        y_cross = _select(now, y0, y_cross)
        crossed = crossed | now
        y_error = _select(live & ~crossed, y_error, jtu.tree_map(jnp.zeros_like, y_error))
        return y1, y_error, dict(y0=y0, y1=y1), (inner_state, crossed, t_cross, y_cross), diffrax.RESULTS.successful


class SegmentResult(eqx.Module):
    """One run's segment: the state reached and when, the accepted steps, diffrax's result code,
    and whether the run crossed the divergence bound (its state and time are then that step's)."""

    y1: object
    t_reached: Scalar
    num_steps: Array
    result: Array
    crossed: Bool[Array, ""]


def lockstep_segment(solve_one: Callable, term, solver, rtol: float, atol: float, max_steps: int, bound: float,
                     full_args: Callable) -> Callable:
    """``solve_one(ta, tb, live, dt, y0, run_args) -> SegmentResult`` (one run's diffeqsolve of a
    segment), made lock-step under ``jax.vmap``: the batched call is one diffeqsolve of the whole
    batch with ``Lockstep(solver)``. Save times that differ between runs (a batched ``ta``/``tb``)
    fall back to the per-run solve."""

    fn = jax.custom_batching.custom_vmap(solve_one)

    @fn.def_vmap
    def rule(axis_size, in_batched, ta, tb, live, dt, y0, run_args):
        axes = tuple(jtu.tree_map(lambda b: 0 if b else None, b) for b in in_batched)

        def per_run():
            return jax.vmap(solve_one, in_axes=axes)(ta, tb, live, dt, y0, run_args)

        if in_batched[0] or in_batched[1]:  # save times that differ between runs
            out = per_run()
            return out, jtu.tree_map(lambda _: True, out)
        out = _lockstep(axis_size, axes, ta, tb, live, dt, y0, run_args)
        # A segment that ran out of steps is solved again run by run, so that only the runs that
        # need more steps are flagged, as in the default mode.
        out = jax.lax.cond(jnp.any(out.result == diffrax.RESULTS.max_steps_reached._value), per_run, lambda: out)
        return out, jtu.tree_map(lambda _: True, out)

    def _lockstep(axis_size, axes, ta, tb, live, dt, y0, run_args) -> SegmentResult:
        _, _, _, dt_axis, y0_axes, args_axes = axes
        live = jnp.broadcast_to(live, (axis_size,))
        y0 = jtu.tree_map(lambda x, a: x if a == 0 else jnp.broadcast_to(x, (axis_size,) + x.shape), y0, y0_axes)
        if dt_axis == 0:  # the smallest first step of the live runs (the controller adapts it)
            dt = jnp.min(jnp.where(live, dt, jnp.inf))
            dt = jnp.where(jnp.isfinite(dt), dt, 1e-3 * (tb - ta) + 1e-12)
        lock = Lockstep(inner=solver, term=term, args_axes=args_axes, full_args=full_args, bound=bound)
        sol = diffrax.diffeqsolve(
            lock.batched_term(), lock, ta, tb, dt, y0, args=(live, run_args),
            saveat=diffrax.SaveAt(t1=True, solver_state=True),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, norm=batch_rms_max),
            max_steps=max_steps, throw=False,
        )
        _, crossed, t_cross, y_cross = sol.solver_state
        y1 = jtu.tree_map(lambda a: a[0], sol.ys)
        t_reached = sol.ts[0]
        # A run past the bound at the segment's end crossed at its last accepted step.
        last = live & ~crossed & jax.vmap(lambda y: diverged(y, bound))(y1)
        t_cross = jnp.where(last, t_reached, t_cross)
        crossed = crossed | last
        return SegmentResult(
            y1=_select(crossed, y_cross, y1),
            t_reached=jnp.where(crossed, t_cross, t_reached),
            num_steps=jnp.broadcast_to(sol.stats["num_steps"], (axis_size,)),
            result=jnp.broadcast_to(sol.result._value, (axis_size,)),
            crossed=crossed,
        )

    return fn
