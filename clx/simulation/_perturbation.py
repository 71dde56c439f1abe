"""Robustness inputs (SPEC section 7), drawn per run from the run's PRNG key.

- sensor noise ``n(t)`` on ``q``: band-limited, ``n_j(t) = sum_k a sin(w_kj t + phi_kj)`` with
  ``K`` tones per joint, frequencies uniform on ``[0, noise_cutoff)`` and phases uniform on
  ``[0, 2 pi)``; ``a = noise_rms sqrt(2 / K)``, so ``noise_rms`` is the RMS of each joint's noise
  (over the random phases at any fixed ``t``, and over time for distinct frequencies). A
  full-state law also measures ``dq + n'(t)``: the velocity of the noisy position signal (what
  differentiating the encoder gives), not an independent velocity noise;
- a torque disturbance ``d(t)`` added to ``tau`` in the plant, the same construction with
  amplitude ``disturbance_max / K`` per tone, so ``|d_j(t)| <= disturbance_max`` at every ``t``;
- unmodelled Coulomb friction ``coulomb tanh(dq / coulomb_eps)`` opposing the motion, absent from
  the regressor (smooth, so the closed loop stays an ODE; a small ``coulomb_eps`` makes it stiff);
- slow drift of the plant parameters ``theta(t) = theta (1 + drift sin(drift_omega t + phi))``
  with one random phase per parameter (keep ``drift`` small enough that ``M(q)`` stays positive
  definite: ``drift < 1`` is checked, physical validity is the caller's).

Every signal is a closed-form function of ``t``, so the closed loop stays an ODE and a run is
reproducible from its key alone, whatever batch or chunk it is computed in. The levels only
scale what the key fixes (frequencies, phases): the same sample at two noise levels sees the same
waveform, scaled. At all-zero levels every input adds exact zeros (``q + 0``, ``tau + 0``,
``theta * 1``).
"""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._misc import as_float_array, cos, is_concrete, sin
from ..systems._system import AbstractSystem
from .._types import Array, Float, JointVector, ParamVector, Scalar

DEFAULT_TONES = 16


class PerturbationLevels(eqx.Module):
    """How strong each robustness input is (all off by default). Scalars, possibly traced (a vmap
    over levels). Units: rad, rad/s, N m."""

    noise_rms: Scalar = eqx.field(converter=as_float_array, default=0.0)
    noise_cutoff: Scalar = eqx.field(converter=as_float_array, default=30.0)
    disturbance_max: Scalar = eqx.field(converter=as_float_array, default=0.0)
    disturbance_cutoff: Scalar = eqx.field(converter=as_float_array, default=5.0)
    coulomb: Scalar = eqx.field(converter=as_float_array, default=0.0)
    coulomb_eps: Scalar = eqx.field(converter=as_float_array, default=0.05)
    drift: Scalar = eqx.field(converter=as_float_array, default=0.0)
    drift_omega: Scalar = eqx.field(converter=as_float_array, default=0.1)

    def __check_init__(self):
        for name in LEVEL_RULES:
            _check_scalar(name, getattr(self, name))

    @staticmethod
    def from_mapping(levels: Mapping) -> "PerturbationLevels":
        """From a config mapping; an unknown key raises ValueError naming the allowed ones."""
        allowed = tuple(PerturbationLevels.__dataclass_fields__)
        unknown = sorted(set(levels) - set(allowed))
        if unknown:
            raise ValueError(f"perturbation: unknown level(s) {unknown}; allowed: {list(allowed)}")
        return PerturbationLevels(**dict(levels))


# Each level's allowed values: (test, rule text). Pure Python, so a config check needs no jax.
_NONNEGATIVE = (lambda v: v >= 0, ">= 0")
_POSITIVE = (lambda v: v > 0, "> 0")
LEVEL_RULES = {
    "noise_rms": [_NONNEGATIVE],
    "noise_cutoff": [_POSITIVE],
    "disturbance_max": [_NONNEGATIVE],
    "disturbance_cutoff": [_POSITIVE],
    "coulomb": [_NONNEGATIVE],
    "coulomb_eps": [_POSITIVE],
    "drift": [_NONNEGATIVE, (lambda v: v < 1, "< 1 (theta(t) must keep its sign)")],
    "drift_omega": [_POSITIVE],
}


def check_level(name: str, value: float) -> None:
    """Raise ValueError unless ``value`` is an allowed value of level ``name``."""
    for ok, rule in LEVEL_RULES[name]:
        if not bool(ok(float(value))):
            raise ValueError(f"perturbation.{name} must be {rule}, got {float(value)}")


def _check_scalar(name, value):
    if jnp.ndim(value) != 0:
        raise ValueError(f"perturbation.{name} must be a scalar, got shape {jnp.shape(value)}")
    if is_concrete(value):
        check_level(name, float(value))


def _sum_tones(terms: Float[Array, "K n"]) -> Float[Array, " n"]:
    """Sum over the tones in a fixed order (a chain of adds, unlike ``jnp.sum``, whose reduction
    order XLA may change with the batch shape): a run's signal is bit-identical in any batch."""
    total = terms[0]
    for k in range(1, terms.shape[0]):
        total = total + terms[k]
    return total


def _tones(amp, omega, phase, t) -> Float[Array, " n"]:
    return _sum_tones(amp * sin(omega * t + phase))


def _tone_rates(amp, omega, phase, t) -> Float[Array, " n"]:
    return _sum_tones(amp * omega * cos(omega * t + phase))


class Perturbation(eqx.Module):
    """One run's robustness inputs, fixed by its key and levels (``from_key``). Array fields only,
    so a batch of perturbations is a vmap; pass it as ``simulate(..., perturbation=...)``."""

    noise_amp: Float[Array, "K n"]
    noise_omega: Float[Array, "K n"]
    noise_phase: Float[Array, "K n"]
    disturbance_amp: Float[Array, "K n"]
    disturbance_omega: Float[Array, "K n"]
    disturbance_phase: Float[Array, "K n"]
    coulomb: Float[Array, " n"]
    coulomb_eps: Scalar
    drift: Float[Array, " p"]
    drift_omega: Scalar
    drift_phase: Float[Array, " p"]

    @staticmethod
    def from_key(key, levels: PerturbationLevels | Mapping, n: int, p: int, num_tones: int = DEFAULT_TONES) -> "Perturbation":
        """Draw the waveforms from ``key`` and scale them by ``levels``. The key is split into fixed
        streams (noise, disturbance, drift), so each input's waveform depends on the key alone."""
        if isinstance(levels, Mapping):
            levels = PerturbationLevels.from_mapping(levels)
        if int(num_tones) < 1:
            raise ValueError(f"num_tones must be >= 1, got {num_tones}")
        K, n, p = int(num_tones), int(n), int(p)
        dtype = jnp.result_type(float)
        k_noise, k_dist, k_drift = jax.random.split(key, 3)

        def waveform(k, cutoff):
            kw, kp = jax.random.split(k)
            omega = cutoff * jax.random.uniform(kw, (K, n), dtype)
            phase = 2 * np.pi * jax.random.uniform(kp, (K, n), dtype)
            return omega, phase

        noise_omega, noise_phase = waveform(k_noise, levels.noise_cutoff)
        dist_omega, dist_phase = waveform(k_dist, levels.disturbance_cutoff)
        ones = jnp.ones((K, n), dtype)
        return Perturbation(
            noise_amp=levels.noise_rms * np.sqrt(2.0 / K) * ones,
            noise_omega=noise_omega,
            noise_phase=noise_phase,
            disturbance_amp=(levels.disturbance_max / K) * ones,
            disturbance_omega=dist_omega,
            disturbance_phase=dist_phase,
            coulomb=jnp.broadcast_to(levels.coulomb, (n,)).astype(dtype),
            coulomb_eps=levels.coulomb_eps,
            drift=jnp.broadcast_to(levels.drift, (p,)).astype(dtype),
            drift_omega=levels.drift_omega,
            drift_phase=2 * np.pi * jax.random.uniform(k_drift, (p,), dtype),
        )

    def noise(self, t) -> JointVector:
        """Position-sensor noise ``n(t)``."""
        return _tones(self.noise_amp, self.noise_omega, self.noise_phase, t)

    def noise_rate(self, t) -> JointVector:
        """``n'(t)``, the noise on a measured velocity."""
        return _tone_rates(self.noise_amp, self.noise_omega, self.noise_phase, t)

    def disturbance(self, t) -> JointVector:
        """Torque disturbance ``d(t)``, ``|d_j(t)| <= disturbance_max``."""
        return _tones(self.disturbance_amp, self.disturbance_omega, self.disturbance_phase, t)

    def friction(self, dq: JointVector) -> JointVector:
        """Unmodelled Coulomb friction torque ``F_c tanh(dq / eps)`` (opposes the motion)."""
        return self.coulomb * jnp.tanh(dq / self.coulomb_eps)

    def theta(self, theta: ParamVector, t) -> ParamVector:
        """The drifting plant parameters ``theta (1 + delta sin(omega_d t + phi))``."""
        return theta * (1.0 + self.drift * sin(self.drift_omega * t + self.drift_phase))

    def sensed(self, t, q: JointVector, dq: JointVector) -> tuple[JointVector, JointVector]:
        """What the sensors report: ``(q + n(t), dq + n'(t))``."""
        return q + self.noise(t), dq + self.noise_rate(t)

    def plant(self, system: AbstractSystem, t) -> AbstractSystem:
        """The plant at ``t``: ``system`` with ``theta(t)``."""
        return eqx.tree_at(lambda s: s.theta, system, self.theta(system.theta, t))

    def forward_dynamics(self, t, system: AbstractSystem, q: JointVector, dq: JointVector, tau: JointVector) -> JointVector:
        """Acceleration of the perturbed plant: ``theta(t)``, torque ``tau + d(t) - F_c tanh(dq/eps)``."""
        return self.plant(system, t).forward_dynamics(q, dq, tau + self.disturbance(t) - self.friction(dq))
