"""Desired trajectories q_d(t); derivatives are taken by forward-mode autodiff (jvp)."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._misc import as_float_array, check_gain, is_concrete, sin
from .._types import Array, Float, JointVector, ScalarLike


def time_derivatives(fn, t: ScalarLike, order: int) -> tuple[Array, ...]:
    """``(fn(t), fn'(t), ..., fn^(order)(t))`` by nested jvp."""
    t = jnp.asarray(t, dtype=jnp.result_type(float))

    def up_to(k):
        """``s -> (fn(s), ..., fn^(k)(s))`` as one nested jvp, so the lower orders are shared
        with the higher ones instead of being traced again for each order."""
        if k == 0:
            return lambda s: (fn(s),)
        lower = up_to(k - 1)

        def derivatives(s):
            primal, tangent = jax.jvp(lower, (s,), (jnp.ones_like(s),))
            return primal + (tangent[-1],)

        return derivatives

    return up_to(order)(t)


class AbstractTrajectory(eqx.Module):
    """A smooth desired joint trajectory. Only ``position`` is written by hand."""

    @abc.abstractmethod
    def position(self, t: ScalarLike) -> JointVector: ...

    def __call__(self, t: ScalarLike) -> JointVector:
        return self.position(t)

    def derivatives(self, t: ScalarLike, order: int = 3) -> tuple[JointVector, ...]:
        """``(q_d, q_d', ..., q_d^(order))`` at ``t``, by jvp."""
        return time_derivatives(self.position, t, order)


class SinusoidRamp(AbstractTrajectory):
    """``q_d(t) = a sin(w t) (1 - exp(-c t^3))``, default ``a = (0.7, 1.2)`` rad, ``w = 1``, ``c = 0.3``.

    The ramp makes ``q_d'(0) = q_d''(0) = 0`` (Assumption 1).
    """

    amplitude: Array = eqx.field(converter=as_float_array, default=(0.7, 1.2))
    frequency: Array = eqx.field(converter=as_float_array, default=1.0)
    ramp: Array = eqx.field(converter=as_float_array, default=0.3)

    def __check_init__(self):
        if jnp.ndim(self.amplitude) != 1:
            raise ValueError(f"SinusoidRamp.amplitude must be a vector (one entry per joint), got shape {jnp.shape(self.amplitude)}")
        check_gain("frequency", self.frequency)
        check_gain("ramp", self.ramp)

    def position(self, t):
        t = jnp.asarray(t, dtype=jnp.result_type(float))
        return self.amplitude * sin(self.frequency * t) * (1.0 - jnp.exp(-self.ramp * t**3))


def _broadcast_field(name: str, value, shape: tuple[int, ...]) -> Array:
    value = as_float_array(value)
    try:
        return jnp.broadcast_to(value, shape)
    except ValueError:
        raise ValueError(
            f"MultiSine.{name} has shape {jnp.shape(value)}, which does not broadcast to the "
            f"amplitude's shape {shape} (n joints x K sinusoids)"
        ) from None


class MultiSine(AbstractTrajectory):
    """A sum of K sinusoids per joint, optionally started by the ``SinusoidRamp`` ramp::

        q_d,i(t) = g(t) sum_k a_ik sin(w_ik t + phi_ik),   g(t) = 1 - exp(-c t^3)   (ramp=c)
                                                            g(t) = 1                (ramp=None)

    ``amplitude`` (rad or m), ``frequency`` (rad/s) and ``phase`` (rad) are ``(n, K)`` arrays;
    ``frequency`` and ``phase`` may be given as anything that broadcasts to the amplitude's
    shape (a scalar, a row of K per-sinusoid values, ...). All three are array fields, so they
    can be sampled per run (build the trajectory inside ``jax.vmap``). With the ramp,
    ``q_d(0) = q_d'(0) = q_d''(0) = 0`` for any phases (Assumption 1); without it
    ``q_d'(0) = sum_k a_ik w_ik cos(phi_ik)``, in general not zero.
    """

    amplitude: Float[Array, "n K"]
    frequency: Float[Array, "n K"]
    phase: Float[Array, "n K"]
    ramp: Array | None

    def __init__(self, amplitude, frequency, phase=0.0, ramp=0.3):
        self.amplitude = as_float_array(amplitude)
        if self.amplitude.ndim != 2:
            raise ValueError(
                f"MultiSine.amplitude must be an (n, K) array (n joints x K sinusoids), got shape "
                f"{self.amplitude.shape}; one sinusoid per joint is [[a1], [a2], ...]"
            )
        self.frequency = _broadcast_field("frequency", frequency, self.amplitude.shape)
        self.phase = _broadcast_field("phase", phase, self.amplitude.shape)
        self.ramp = None if ramp is None else as_float_array(ramp)

    def __check_init__(self):
        for name in ("amplitude", "frequency", "phase"):
            value = getattr(self, name)
            if is_concrete(value) and not np.all(np.isfinite(np.asarray(value))):
                raise ValueError(f"MultiSine.{name} must be finite, got {np.asarray(value).tolist()}")
        if is_concrete(self.frequency) and np.any(np.asarray(self.frequency) < 0):
            raise ValueError(f"MultiSine.frequency must be >= 0 (rad/s), got {np.asarray(self.frequency).tolist()}")
        if self.ramp is not None:
            check_gain("ramp", self.ramp, allowed_ndim=(0,))

    def position(self, t):
        t = jnp.asarray(t, dtype=jnp.result_type(float))
        q = jnp.sum(self.amplitude * sin(self.frequency * t + self.phase), axis=-1)
        if self.ramp is None:
            return q
        return q * (1.0 - jnp.exp(-self.ramp * t**3))
