"""The controller contract: what a law sees and what it must give back.

A controller never sees the plant: the simulation hands it a ``Measurement`` (``q`` and, only for
full-state controllers, ``dq``), the desired signals, its filters and the stack's CL term, and it
returns the torque and the time derivative of its own internal state. Users write their own laws
against ``AbstractController``; the paper's three laws are in ``_paper_laws``.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ..stacks._policy import StackEntry
from ..stacks._stack import CLTerm, StackMemory
from .._types import Array, JointVector, ParamVector, Regressor, Scalar


class Measurement(eqx.Module):
    """What the sensors give the controller. ``dq`` is ``None`` for output-feedback laws."""

    q: JointVector
    dq: JointVector | None


class Desired(eqx.Module):
    """Desired signals at time t: ``q_d`` and derivatives, ``Y_d`` and (if needed) ``d/dt Y_d``."""

    qd: JointVector
    dqd: JointVector
    ddqd: JointVector
    Yd: Regressor
    dYd: Regressor | None


def without_rate(des: Desired) -> Desired:
    """``des`` without ``dYd`` (what ``record_value`` is given)."""
    return eqx.tree_at(lambda d: d.dYd, des, None, is_leaf=lambda x: x is None)


class Filters(eqx.Module):
    """Filtered torque ``tau_f`` and filtered desired regressor ``Y_df`` (both known to the controller)."""

    tau_f: JointVector
    Y_df: Regressor


class RecordEvent(eqx.Module):
    """What a law sees at a stack instant ``t`` (``AbstractController.record``, ``after_record``):
    the measurement it is allowed (``dq`` is ``None`` for output feedback), the desired signals
    (with ``dYd`` when the law needs it), the raw torque ``tau`` at ``t`` and the filters, the
    measured acceleration ``ddq`` and its regressor ``Y_measured = Y(q, dq, ddq)`` (only for a
    law with ``uses_acceleration = True``, else ``None``), and the stack as it is before this
    instant (``StackMemory``)."""

    t: Scalar
    meas: Measurement
    des: Desired
    tau: JointVector
    filters: Filters
    ddq: JointVector | None
    Y_measured: Regressor | None
    memory: StackMemory


class AbstractController(eqx.Module):
    """Interface every controller implements.

    ``uses_velocity``: whether ``Measurement.dq`` is given. ``needs_regressor_rate``: whether the
    law needs ``d/dt Y_d`` (hence ``q_d'''``). ``theorem``: which of the paper's claims it is
    measured against (``"thm1"``, ``"thm2"``, ``"thm3"`` or ``None`` for baselines).
    """

    beta: eqx.AbstractVar[Array]
    k_theta: eqx.AbstractVar[Array]

    uses_velocity: ClassVar[bool]
    needs_regressor_rate: ClassVar[bool] = False
    uses_acceleration: ClassVar[bool] = False  # RecordEvent.ddq / Y_measured given at stack instants
    theorem: ClassVar[str | None] = None

    @abc.abstractmethod
    def init(self, meas: Measurement, des: Desired, theta_hat0: ParamVector): ...

    @abc.abstractmethod
    def theta_hat(self, state, meas: Measurement, des: Desired) -> ParamVector: ...

    @abc.abstractmethod
    def control(self, t, state, meas: Measurement, des: Desired, filters: Filters, cl: CLTerm):
        """Return ``(tau, d state / dt)``."""

    def filter_gain(self) -> Array:
        """The gain ``beta`` of clx's filters ``tau_f' = beta (tau - tau_f)``, ``Y_df' = beta (Y_d - Y_df)``
        (and of the stack's offline ``Y_df(t_i)``). Default: the field ``beta``. A law whose own
        ``beta`` means something else overrides this to return another field (e.g. ``filter_beta``),
        so its gains and clx's settings do not share a name."""
        return self.beta

    def record_value(self, meas: Measurement, des: Desired) -> Scalar:
        """Value stored with each stack entry (FSFB: ``rho_1(|x(t_i)|)``)."""
        return jnp.zeros((), meas.q.dtype)

    def record_regressor(self, state, filters: Filters, meas: Measurement) -> Regressor | None:
        """Regressor stored with each stack entry; ``None``: the offline desired-state ``Y_df(t_i)``.
        ``meas`` is what the controller measures at ``t_i`` (integral-CL baseline: ``Y_f(t_i)``)."""
        return None

    def record(self, state, event: RecordEvent) -> StackEntry:
        """The candidate entry at a stack instant (the recording policy decides whether it is
        kept). Default: ``record_regressor``'s regressor (``None``: the stack's own, see
        ``clx.simulate``), ``U = tau_f(t)`` and ``record_value`` (given ``des`` without ``dYd``)."""
        return StackEntry(
            Y=self.record_regressor(state, event.filters, event.meas),
            U=event.filters.tau_f,
            rho=self.record_value(event.meas, without_rate(event.des)),
        )

    def after_record(self, state, event: RecordEvent, recorded):
        """The law's state after a stack instant (``recorded``: whether the policy kept the
        candidate); a law may reset or jump its own state here. Default: unchanged."""
        return state

    @abc.abstractmethod
    def error_vector(self, state, q: JointVector, dq: JointVector, des: Desired, theta: ParamVector) -> Array:
        """The theorem's error vector (``y`` or ``v``); analysis only, it may use the velocity."""

    @abc.abstractmethod
    def kappa(self, m1: float, m2: float, n: int, p: int) -> Scalar:
        """The theorem's overshoot constant ``sqrt(lambda2 / lambda1)``."""

    def envelope_rate(self, m1, m2, n: int, p: int, stack_lambda_min) -> Scalar:
        """Optional: the rate ``c`` of the theorem's envelope ``|y(t)| <= kappa |y(0)| exp(-c t)``
        with the theorem's own constants at these gains (``stack_lambda_min``: ``lambda_min`` of
        the recorded stack). NaN, the default: the theorem gives no rate for these gains (its
        damping conditions fail, so its ``gamma <= 0``) or the law claims none."""
        return jnp.full((), jnp.nan, jnp.result_type(float))

    def residual_lemma(self, state, q: JointVector, dq: JointVector, des: Desired, constants, zeta_d1):
        """Optional: the terms of the theorem's bound on the filtered-torque residual,
        ``|Omega| <= rho(s) w``, at this state: ``(w, rho_own(s), rho_appendix(s))``, with the
        bounding function the law's gains use and the one the appendix derives from the plant's
        ``constants`` (``clx.systems.dynamics_constants``; ``zeta_d1 = sup |q_d'|``). ``None``, the
        default: the law's theorem bounds no residual. Analysis only (it may use the velocity)."""
        return None

    def lyapunov(self, state, q: JointVector, dq: JointVector, des: Desired, theta: ParamVector, system, cl: CLTerm,
                 tau: JointVector):
        """Optional: the theorem's Lyapunov function at this state and the terms of its derivative
        along the closed loop, ``(V, terms, bound)``: ``terms`` a dict of named scalars whose sum is
        ``dV/dt``, ``bound`` the proof's upper bound on ``dV/dt`` at this state (NaN: none) (``cl``: the
        CL term active at this instant; ``tau``: the applied torque; ``system``: the true plant).
        ``None``, the default: the law names no Lyapunov function. Analysis only."""
        return None

    def check_dims(self, n: int, p: int) -> None:
        """Raise ValueError if a vector gain does not match the plant (called at trace time)."""

    def cl_gain(self, state):
        """Optional: where the CL term's linear part sits, for a solver that treats it exactly.

        A pytree like ``state``: at the one leaf ``v`` whose rate contains
        ``k_theta G sum_i Y_i^T (U_i - Y_i th)`` with ``th = v + (terms free of v)``, the
        symmetric positive-definite ``p x p`` gain ``G``; ``None`` at every other leaf. The
        default ``None``: the law exposes no structure and is integrated explicitly."""
        return None
