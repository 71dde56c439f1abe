"""A published-style concurrent-learning law, written against clx's public API only.

Two-link arm, actual-state (Slotine-Li) regressor, gradient + concurrent-learning update::

    e = q_d - q;  s = e' + lam e;  q_r' = q_d' + lam e;  q_r'' = q_d'' + lam e'
    tau = Y(q, q', q_r', q_r'') th + K_D s
    th' = beta [Y(q, q', q_r', q_r'')^T s + k_theta sum_i Y_i^T (U_i - Y_i th)]

with a history stack of (measured-acceleration regressor ``Y(q, q', q'')``, raw torque) pairs
that keeps a point when its smallest singular value, its torque and its distance to every stored
point pass thresholds, and stops recording once ``lambda_min(sum Y_i^T Y_i)`` exceeds 1: the
stack's ``ThresholdNovelty`` policy (``threshold_cl.yaml``), checked at every 5-ms step of a
forward-Euler loop (``solver: {method: euler, dt0: 0.005}``).

``beta`` is the law's own adaptation gain; clx's filters (unused by this
law) run on ``filter_beta`` (``filter_gain``), so the two do not share a name.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

import clx


class ThresholdCL(clx.controllers.AbstractController):
    model: clx.systems.AbstractSystem | None = None
    lam: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    kd: jax.Array = eqx.field(converter=jnp.asarray, default=20.0)
    beta: jax.Array = eqx.field(converter=jnp.asarray, default=2.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=0.3)
    filter_beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)

    uses_velocity: ClassVar[bool] = True
    uses_acceleration: ClassVar[bool] = True  # the stack stores measured-acceleration regressors
    needs_model: ClassVar[bool] = True  # the plant's structure, for the actual-state regressor

    def filter_gain(self):
        return self.filter_beta

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return state

    def _reference(self, q, dq, des):
        e, de = des.qd - q, des.dqd - dq
        return e, de + self.lam * e, des.dqd + self.lam * e, des.ddqd + self.lam * de

    def control(self, t, state, meas, des, filters, cl):
        _, s, v, a = self._reference(meas.q, meas.dq, des)
        Y = self.model.slotine_li_regressor(meas.q, meas.dq, v, a)
        return Y @ state + self.kd * s, self.beta * (Y.T @ s + self.k_theta * cl(state))

    def record(self, state, event):
        return clx.stacks.StackEntry(Y=event.Y_measured, U=event.tau, rho=jnp.zeros(()))

    def error_vector(self, state, q, dq, des, theta):
        e, s, _, _ = self._reference(q, dq, des)
        return jnp.concatenate([e, s, theta - state])

    def kappa(self, m1, m2, n, p):
        raise NotImplementedError  # no exponential bound is claimed here
