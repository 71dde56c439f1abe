"""A user's own adaptive law for clx: gradient adaptation with sigma-modification (no CL).

Written only against clx's public interface (``clx.controllers.AbstractController``). Use it
from a config (``controller: {module: sigma_mod.py, name: SigmaMod, gains: {...}}``, see
``sigma_mod.yaml``) or from Python::

    from sigma_mod import SigmaMod
    sol = clx.simulate(system, SigmaMod(sigma=0.05), trajectory, stack, q0=..., theta_hat0=..., t1=10.0)
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import clx


def _float_array(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def _check_positive(name, value, allow_zero=False):
    """Refuse a bad concrete gain at once; a traced gain (sampled or swept in a batch) is skipped."""
    if jnp.ndim(value) > 1:
        raise ValueError(f"SigmaMod.{name} must be a scalar or a vector (a diagonal), got shape {jnp.shape(value)}")
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value)
    if not (np.all(np.isfinite(v)) and np.all(v >= 0 if allow_zero else v > 0)):
        raise ValueError(f"SigmaMod.{name} must be finite and {'>= 0' if allow_zero else '> 0'}, got {v.tolist()}")


class SigmaMod(clx.controllers.AbstractController):
    """Gradient adaptation with sigma-modification, full state, desired-state regressor::

        e = q_d - q;   r = e' + alpha e
        tau = Y_d th + K_p e + K_r r
        th' = Gamma Y_d^T r - sigma Gamma th

    The torque and the gradient term are those of the Theorem-1 law without concurrent learning
    (``clx.controllers.NoCL`` with its default ``k_n1 = 0``); ``sigma = 0`` is that law. The
    leakage ``-sigma Gamma th`` is the fixed sigma-modification of Ioannou and Kokotovic (1983;
    Ioannou and Sun, *Robust Adaptive Control*, 1996, ch. 8): with
    ``V = 1/2 r^T M r + 1/2 e^T K_p e + 1/2 th~^T Gamma^-1 th~`` it adds
    ``-sigma th~^T th <= -sigma/2 |th~|^2 + sigma/2 |theta|^2`` to ``V'``, so the estimate stays
    bounded without persistent excitation and under bounded disturbances, at the price of a bias:
    the errors are only ultimately bounded (by a bound that grows with ``sigma |theta|^2``) and
    ``th`` does not converge to ``theta`` for ``sigma > 0``. No theorem of the paper covers it
    (``theorem = None``); ``kappa`` is the reference constant ``sqrt(lambda2 / lambda1)`` of that
    ``V`` (``lambda1 = 1/2 min(K_p, m1, 1/Gamma)``, ``lambda2 = 1/2 max(K_p, m2, 1/Gamma)``).

    ``alpha``, ``kp``, ``kr``: scalars or per-joint vectors; ``gamma``: scalar or per-parameter
    vector; ``sigma >= 0``; ``beta``: gain of the filters ``tau_f``, ``Y_df`` the simulation keeps
    for every law (unused here); ``k_theta`` is fixed at 0 (no CL; the interface has the field).
    """

    alpha: jax.Array = eqx.field(converter=_float_array, default=2.0)
    kp: jax.Array = eqx.field(converter=_float_array, default=20.0)
    kr: jax.Array = eqx.field(converter=_float_array, default=20.0)
    gamma: jax.Array = eqx.field(converter=_float_array, default=5.0)
    sigma: jax.Array = eqx.field(converter=_float_array, default=0.01)
    beta: jax.Array = eqx.field(converter=_float_array, default=5.0)
    k_theta: jax.Array = eqx.field(converter=_float_array, default=0.0)

    uses_velocity: ClassVar[bool] = True

    def __check_init__(self):
        for name in ("alpha", "kp", "kr", "gamma", "beta"):
            _check_positive(name, getattr(self, name))
        _check_positive("sigma", self.sigma, allow_zero=True)
        if jnp.ndim(self.sigma) != 0 or jnp.ndim(self.beta) != 0:
            raise ValueError("SigmaMod.sigma and SigmaMod.beta must be scalars")
        if not isinstance(self.k_theta, jax.core.Tracer) and np.any(np.asarray(self.k_theta) != 0):
            raise ValueError(f"SigmaMod has no concurrent learning: k_theta must be 0, got {np.asarray(self.k_theta).tolist()}")

    def check_dims(self, n, p):
        for name, dim in (("alpha", n), ("kp", n), ("kr", n), ("gamma", p)):
            shape = jnp.shape(getattr(self, name))
            if shape not in ((), (dim,)):
                raise ValueError(f"SigmaMod.{name} has shape {shape}, expected () or ({dim},)")

    def init(self, meas, des, theta_hat0):
        return theta_hat0  # the state is the estimate itself

    def theta_hat(self, state, meas, des):
        return state

    def _errors(self, q, dq, des):
        e = des.qd - q
        return e, des.dqd - dq + self.alpha * e

    def control(self, t, state, meas, des, filters, cl):
        e, r = self._errors(meas.q, meas.dq, des)
        tau = des.Yd @ state + self.kp * e + self.kr * r
        d_theta_hat = self.gamma * (des.Yd.T @ r - self.sigma * state)
        return tau, d_theta_hat

    def error_vector(self, state, q, dq, des, theta):
        e, r = self._errors(q, dq, des)
        return jnp.concatenate([e, r, theta - state])

    def kappa(self, m1, m2, n, p):
        kp = jnp.broadcast_to(self.kp, (n,))
        gamma = jnp.broadcast_to(self.gamma, (p,))
        lam1 = 0.5 * jnp.minimum(jnp.minimum(jnp.min(kp), m1), 1.0 / jnp.max(gamma))
        lam2 = 0.5 * jnp.maximum(jnp.maximum(jnp.max(kp), m2), 1.0 / jnp.min(gamma))
        return jnp.sqrt(lam2 / lam1)
