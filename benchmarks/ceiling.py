"""The practical ceiling: fixed-step RK4 of the same closed loop, fused into ``lax.scan``s.

``clx.closed_loop_vector_field`` with a fixed step ``h``: one scan of RK4 steps per segment
between the stack's instants (the step is shrunk slightly in each segment so that steps land on
the instants), ``U_i = tau_f(t_i)`` recorded at each instant as clx does. There is no error
estimate, no step-size control, no save or divergence logic, and every run of a vmapped batch
shares the time grid, so the desired trajectory is computed once per stage for the whole batch:
this is as little arithmetic as this closed loop allows on this machine.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

import clx
from clx import ClosedLoopState, measure
from clx.controllers import Filters


def rk4_run(system, controller, trajectory, stack, q0, theta_hat0, *, t1: float, h: float):
    """Final closed-loop state of one run (vmap it for a batch). ``h``: the largest step."""
    n, p = system.n, system.p
    dtype = q0.dtype
    times = [float(t) for t in np.asarray(stack.times) if t < t1]
    Y = clx.stack_regressors(system, trajectory, stack, controller.beta)
    memory = clx.StackMemory.empty(Y)
    des0 = clx.desired(system, trajectory, 0.0, controller.needs_regressor_rate)
    dq0 = jnp.zeros((n,), dtype)
    state = ClosedLoopState(
        q=q0, dq=dq0, tau_f=jnp.zeros((n,), dtype), Y_df=jnp.zeros((n, p), dtype),
        ctrl=controller.init(measure(controller, q0, dq0), des0, theta_hat0),
    )
    bounds = [0.0, *times, float(t1)]
    for k in range(len(bounds) - 1):
        ta, tb = bounds[k], bounds[k + 1]
        steps = max(1, math.ceil((tb - ta) / h - 1e-9))
        hk = (tb - ta) / steps
        args = (system, controller, trajectory, clx.CLTerm.from_memory(memory))

        def f(t, s, args=args):
            return clx.closed_loop_vector_field(t, s, args)

        def step(s, i, ta=ta, hk=hk, f=f):
            t = ta + i * hk
            axpy = lambda a, k, c: jtu.tree_map(lambda x, y: x + c * y, a, k)
            k1 = f(t, s)
            k2 = f(t + 0.5 * hk, axpy(s, k1, 0.5 * hk))
            k3 = f(t + 0.5 * hk, axpy(s, k2, 0.5 * hk))
            k4 = f(t + hk, axpy(s, k3, hk))
            s = jtu.tree_map(lambda x, a, b, c, d: x + (hk / 6) * (a + 2 * b + 2 * c + d), s, k1, k2, k3, k4)
            return s, None

        state, _ = jax.lax.scan(step, state, jnp.arange(steps, dtype=dtype))
        if k < len(bounds) - 2:
            des = clx.desired(system, trajectory, tb, False)
            meas = measure(controller, state.q, state.dq)
            memory = memory.record(
                0, k, state.tau_f, controller.record_value(meas, des),
                controller.record_regressor(state.ctrl, Filters(state.tau_f, state.Y_df), meas),
            )
    return state


def num_steps(stack, t1: float, h: float) -> int:
    times = [float(t) for t in np.asarray(stack.times) if t < t1]
    bounds = [0.0, *times, float(t1)]
    return sum(max(1, math.ceil((b - a) / h - 1e-9)) for a, b in zip(bounds[:-1], bounds[1:]))
