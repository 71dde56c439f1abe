"""A user's own concurrent-learning law for clx: CL with a continuous-time memory.

Written only against clx's public interface (``clx.controllers.AbstractController``). Use it
from a config (``controller: {module: memory_cl.py, name: MemoryCL, gains: {...}}``, see
``memory_cl.yaml``) or from Python::

    from memory_cl import MemoryCL
    sol = clx.simulate(system, MemoryCL(forgetting=0.2), trajectory, stack, q0=..., theta_hat0=..., t1=20.0)
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import clx


def _float_array(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


class MemoryState(eqx.Module):
    """The law's state: the estimate and the memory ``(Omega, omega)``."""

    theta_hat: jax.Array  # (p,)
    Omega: jax.Array  # (p, p)
    omega: jax.Array  # (p,)


class MemoryCL(clx.controllers.AbstractController):
    """Concurrent learning whose memory is an integral with forgetting instead of N recorded points.

    The Theorem-1 law (``clx.controllers.FSFB``, without its ``v_r`` damping) with the stack sum
    ``sum_i Y_i^T (U_i - Y_i th)`` replaced by ``omega - Omega th``, where::

        Omega' = -l Omega + Y_df^T Y_df,   omega' = -l omega + Y_df^T tau_f,   Omega(0) = omega(0) = 0
        i.e.  omega(t) - Omega(t) th = int_0^t e^{-l (t - s)} Y_df(s)^T (tau_f(s) - Y_df(s) th) ds

        e = q_d - q;  r = e' + alpha e;  tau = Y_d th + K_p e + K_r r
        th' = Gamma [Y_d^T r + k_theta (omega - Omega th)]

    This is Kreisselmeier's regressor extension (G. Kreisselmeier, "Adaptive observers with
    exponential rate of convergence", IEEE TAC 22(1), 1977), used as the memory of a concurrent-
    learning law as in the "memory regressor extension" of S. B. Roy, S. Bhasin and I. N. Kar
    ("Combined MRAC for unknown MIMO LTI systems with parameter convergence", IEEE TAC 63(1),
    2018): every past instant is recorded, weighted by ``e^{-l (t - s)}``, so no recording
    instants are chosen and the excitation ``lambda_min(Omega(t))`` is available online (it
    replaces the stack's ``lambda_min(sum_i Y_i^T Y_i)``). Their result: if
    ``lambda_min(Omega(t)) >= c > 0`` from some time on (interval excitation with ``l = 0``,
    persistent excitation with ``l > 0``) and the identity ``tau_f = Y_df theta`` holds, the
    estimation error converges exponentially, at a rate that grows with ``k_theta c``.
    Here, as in Theorem 1's desired-state stack, ``tau_f - Y_df theta`` is not zero while the
    tracking error is not, which leaves a bias. ``l > 0`` keeps ``Omega`` bounded (with
    ``l = 0`` it grows without bound and the ODE becomes stiff) and forgets the transient.

    ``theorem = None``: the paper claims nothing for it; ``kappa`` is the reference constant of
    ``V = 1/2 r^T M r + 1/2 e^T K_p e + 1/2 th~^T Gamma^-1 th~``. The simulation still records
    its stack (the ``stack`` argument of ``clx.simulate``); this law does not use it.
    ``alpha``, ``kp``, ``kr``: scalars or per-joint vectors; ``gamma``: scalar or per-parameter
    vector; ``k_theta >= 0``, ``forgetting = l >= 0``, ``beta > 0`` (the filters' gain): scalars.
    """

    alpha: jax.Array = eqx.field(converter=_float_array, default=2.0)
    kp: jax.Array = eqx.field(converter=_float_array, default=20.0)
    kr: jax.Array = eqx.field(converter=_float_array, default=20.0)
    gamma: jax.Array = eqx.field(converter=_float_array, default=5.0)
    k_theta: jax.Array = eqx.field(converter=_float_array, default=1.0)
    forgetting: jax.Array = eqx.field(converter=_float_array, default=0.2)
    beta: jax.Array = eqx.field(converter=_float_array, default=5.0)

    uses_velocity: ClassVar[bool] = True

    def __check_init__(self):
        for name in ("alpha", "kp", "kr", "gamma", "k_theta", "forgetting", "beta"):
            value = getattr(self, name)
            max_ndim = 0 if name in ("k_theta", "forgetting", "beta") else 1
            if jnp.ndim(value) > max_ndim:
                raise ValueError(f"MemoryCL.{name} must be a {'scalar' if max_ndim == 0 else 'scalar or vector'}, "
                                 f"got shape {jnp.shape(value)}")
            if isinstance(value, jax.core.Tracer):  # sampled or swept: checked by the sampler
                continue
            v = np.asarray(value)
            zero_ok = name in ("k_theta", "forgetting")
            if not (np.all(np.isfinite(v)) and np.all(v >= 0 if zero_ok else v > 0)):
                raise ValueError(f"MemoryCL.{name} must be finite and {'>= 0' if zero_ok else '> 0'}, got {v.tolist()}")

    def check_dims(self, n, p):
        for name, dim in (("alpha", n), ("kp", n), ("kr", n), ("gamma", p)):
            shape = jnp.shape(getattr(self, name))
            if shape not in ((), (dim,)):
                raise ValueError(f"MemoryCL.{name} has shape {shape}, expected () or ({dim},)")

    def init(self, meas, des, theta_hat0):
        p = theta_hat0.shape[0]
        return MemoryState(theta_hat=theta_hat0, Omega=jnp.zeros((p, p), theta_hat0.dtype), omega=jnp.zeros_like(theta_hat0))

    def theta_hat(self, state, meas, des):
        return state.theta_hat

    def _errors(self, q, dq, des):
        e = des.qd - q
        return e, des.dqd - dq + self.alpha * e

    def control(self, t, state, meas, des, filters, cl):
        e, r = self._errors(meas.q, meas.dq, des)
        th = state.theta_hat
        tau = des.Yd @ th + self.kp * e + self.kr * r
        d_theta_hat = self.gamma * (des.Yd.T @ r + self.k_theta * (state.omega - state.Omega @ th))
        Ydf = filters.Y_df
        d_Omega = Ydf.T @ Ydf - self.forgetting * state.Omega
        d_omega = Ydf.T @ filters.tau_f - self.forgetting * state.omega
        return tau, MemoryState(theta_hat=d_theta_hat, Omega=d_Omega, omega=d_omega)

    def error_vector(self, state, q, dq, des, theta):
        e, r = self._errors(q, dq, des)
        return jnp.concatenate([e, r, theta - state.theta_hat])

    def kappa(self, m1, m2, n, p):
        kp = jnp.broadcast_to(self.kp, (n,))
        gamma = jnp.broadcast_to(self.gamma, (p,))
        lam1 = 0.5 * jnp.minimum(jnp.minimum(jnp.min(kp), m1), 1.0 / jnp.max(gamma))
        lam2 = 0.5 * jnp.maximum(jnp.maximum(jnp.max(kp), m2), 1.0 / jnp.min(gamma))
        return jnp.sqrt(lam2 / lam1)


def memory_lambda_min(solution: clx.Solution) -> jax.Array:
    """``lambda_min(Omega(t1))`` of a run simulated with ``save_state=True`` or not (final state)."""
    return jnp.linalg.eigvalsh(solution.final_state.ctrl.Omega)[..., 0]
