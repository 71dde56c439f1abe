"""Step-size control of the closed-loop solve: diffrax's PID controller (by composition) with a
divergence guard on every accepted state."""

import diffrax
import jax.numpy as jnp
import jax.tree_util as jtu

from .._types import Array, Bool, Scalar


def _sum_squares(tree) -> Scalar:
    return sum(jnp.sum(x * x) for x in jtu.tree_leaves(tree))


def diverged(s, bound) -> Bool[Array, ""]:
    """``|s| >= bound`` or non-finite (an overflowing square reads as diverged too)."""
    return ~(_sum_squares(s) < bound * bound)


def rms_norm(tree) -> Scalar:
    """Plain RMS norm for the error control (``optx.rms_norm`` guards overflow and the gradient at
    zero, which this use needs neither of: the scaled error is O(1) and not differentiated)."""
    size = sum(x.size for x in jtu.tree_leaves(tree))
    return jnp.sqrt(_sum_squares(tree) / size)


STUCK_STEP = 1e-10  # relative step (to max(1, |t|)) below which a non-finite state ends the run


class GuardedController(diffrax.AbstractAdaptiveStepSizeController):
    """PID step-size control (``pid``, by composition) that also ends the solve once an accepted
    state's norm reaches ``bound``, or a step shorter than ``STUCK_STEP`` still gives a non-finite
    state (result ``event_occurred``, read as ``Status.DIVERGED``). Same
    semantics as a boolean ``diffrax.Event`` on the accepted state, without the event's per-step
    machinery (its condition call and the dense-output carry)."""

    pid: diffrax.PIDController
    bound: float = 1e6

    @property
    def rtol(self):
        return self.pid.rtol

    @property
    def atol(self):
        return self.pid.atol

    @property
    def norm(self):
        return self.pid.norm

    def wrap(self, direction):
        return GuardedController(pid=self.pid.wrap(direction), bound=self.bound)

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        return self.pid.init(terms, t0, t1, y0, dt0, args, func, error_order)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        keep, next_t0, next_t1, made_jump, state, result = self.pid.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
        )
        blew_up = keep & diverged(y1_candidate, self.bound)
        # A state that is not finite after a step too short to matter (a NaN torque, say) would have
        # the PID controller reject and shrink the step until max_steps: the run has diverged.
        stuck = ~keep & diverged(y1_candidate, jnp.inf) & (t1 - t0 <= STUCK_STEP * jnp.maximum(1.0, jnp.abs(t0)))
        result = diffrax.RESULTS.where(blew_up | stuck, diffrax.RESULTS.event_occurred, result)
        return keep, next_t0, next_t1, made_jump, state, result


def fixed_step(solver: diffrax.AbstractSolver) -> bool:
    """Whether ``solver`` gives no error estimate (``diffrax.Euler``): it runs on constant steps."""
    return not isinstance(solver, diffrax.AbstractAdaptiveSolver)


class GuardedConstantStep(diffrax.AbstractStepSizeController):
    """Constant steps of ``dt0`` for a solver without an error estimate, with the divergence guard
    of ``GuardedController``. A solve over ``[t0, t1]`` takes ``round((t1 - t0) / dt0)`` equal
    steps (at least one): boundaries on the ``dt0`` grid give the grid's steps exactly, where
    ``diffrax.ConstantStepSize``'s ``ceil`` would add a sliver step to a span that rounding made
    a hair longer than a whole number of steps."""

    bound: float = 1e6

    def wrap(self, direction):
        return self

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        if dt0 is None:
            raise ValueError("a fixed-step solver (no error estimate) needs dt0")
        steps = jnp.maximum(jnp.round((t1 - t0) / dt0), 1.0)
        return t0 + (t1 - t0) / steps, (jnp.ones((), jnp.int32), steps, t0, t1)

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        done, steps, start, end = controller_state
        done = done + 1
        t_next = jnp.where(done >= steps, end, start + (end - start) * (done / steps))
        result = diffrax.RESULTS.where(diverged(y1_candidate, self.bound), diffrax.RESULTS.event_occurred,
                                       diffrax.RESULTS.successful)
        return True, t1, t_next, False, (done, steps, start, end), result
