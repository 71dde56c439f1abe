"""Baseline controllers a user compares the paper's laws against (SPEC section 6).

All four are full-state laws (they are given ``q`` and ``q'``); none is the subject of a
theorem of the paper, so ``theorem = None``. Their ``kappa`` is a reference value only: the
constant of the same quadratic Lyapunov bound with their own gains.

- ``NoCL`` (registry ``no_cl``): the Theorem-1 law without concurrent learning (DCAL-style
  gradient law, desired regressor), i.e. ``FSFB`` with ``k_theta`` fixed at 0.
- ``SlotineLi`` (``slotine_li``): Slotine-Li adaptive control with the actual-state regressor.
- ``ICL`` (``icl``): concurrent learning whose stack holds the actual-state filtered regressor
  ``Y_f(t_i)`` built online from measured ``q, q'`` (integral CL, Parikh, Kamalapurkar and
  Dixon 2019), with the FSFB torque and gradient term.
- ``AccelCL`` (``accel_cl``): concurrent learning from the measured acceleration and the raw
  torque (Chowdhary and Johnson 2011), for a stack with an online recording policy.

The refreshed stack of section 3 is a stack option (``clx.Stack(..., refresh=clx.Refresh(T))``),
not a controller.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._controller import AbstractController, Measurement, RecordEvent, without_rate
from .._misc import as_float_array, check_dim, check_gain, gain_apply, gain_matrix, is_concrete
from ._paper_laws import AbstractGradientCL, _AbstractEstimateStateGradientCL, _inverse_range, _kappa
from ..stacks._policy import StackEntry
from ..systems._system import AbstractSystem, theta_jacobian
from .._types import Array, JointVector, ParamVector, Regressor


class NoCL(_AbstractEstimateStateGradientCL):
    """Gradient adaptive law without concurrent learning (DCAL-style, desired regressor).

    It is ``FSFB`` with ``k_theta = 0``::

        r = e' + alpha e;   tau = Y_d th + K_p e + K_r r + v_r;   th' = Gamma Y_d^T r
        v_r = k_n1 rho_2(|x|)^2 r        (the k_n2 term carries k_theta, hence vanishes)

    Every FSFB gain is accepted; ``k_theta`` defaults to 0 and any other (concrete) value
    raises ``ValueError`` (it stays a field so that a resolved config listing ``k_theta: 0.0``
    reloads; like every gain check, this one is skipped for traced values). The stack is still
    recorded by the simulation but takes no part in the law.
    """

    alpha: Array = eqx.field(converter=as_float_array, default=2.0)
    kp: Array = eqx.field(converter=as_float_array, default=20.0)
    kr: Array = eqx.field(converter=as_float_array, default=20.0)
    gamma: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=0.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)
    kn1: Array = eqx.field(converter=as_float_array, default=0.0)
    kn2: Array = eqx.field(converter=as_float_array, default=0.0)
    rho1: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))
    rho2: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))

    theorem: ClassVar[str | None] = None

    def __check_init__(self):
        if is_concrete(self.k_theta) and np.any(np.asarray(self.k_theta) != 0):
            raise ValueError(f"NoCL is FSFB with k_theta = 0; got k_theta={np.asarray(self.k_theta).tolist()}")


class SlotineLi(AbstractController):
    """Slotine-Li adaptive control, actual-state regressor (full state)::

        e = q_d - q;   s = e' + Lambda e;   q_r' = q_d' + Lambda e;   q_r'' = q_d'' + Lambda e'
        tau = Y(q, q', q_r', q_r'') th + K_D s
        th' = Gamma [Y(q, q', q_r', q_r'')^T s + k_theta sum Y_i^T (U_i - Y_i th)]

    with ``Y(q, q', v, a) theta = M(q) a + C(q, q') v + G(q) + F(v)``
    (``system.slotine_li_regressor``). The law needs that regressor's *structure*, so, like
    ``ICL``, it holds a ``model``: an ``AbstractSystem`` used only for its regressor function,
    whose ``theta`` is never read. The plant's true parameters never reach the controller.

    Classic Slotine-Li is ``k_theta = 0`` (the default). Then, with linear friction,
    ``M s' + (C + F_d + K_D) s = Y theta_tilde`` and ``V = s^T M s / 2 + theta_tilde^T Gamma^-1
    theta_tilde / 2`` obeys ``V' = -s^T (K_D + F_d) s <= 0``. An optional CL term uses the
    (offline, desired-state) stack regressors ``Y_df(t_i)``; with it, ``V`` need not decrease.

    ``K_D s = K_D e' + K_D Lambda e``: with ``Lambda = 2``, ``K_D = 20`` the PD part is
    ``40 e + 20 e'`` (FSFB's ``K_p e + K_r r`` with ``alpha = 2``, ``kp = kr = 20`` is ``60 e + 20 e'``).
    ``kappa`` is a reference value: ``V`` bounds ``s`` and ``theta_tilde`` only, and no
    exponential bound is claimed for this law.
    """

    model: AbstractSystem | None = None
    lam: Array = eqx.field(converter=as_float_array, default=2.0)
    kd: Array = eqx.field(converter=as_float_array, default=20.0)
    gamma: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=0.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)

    uses_velocity: ClassVar[bool] = True
    needs_model: ClassVar[bool] = True
    theorem: ClassVar[str | None] = None

    def __check_init__(self):
        for name in ("lam", "kd", "beta"):
            check_gain(name, getattr(self, name))
        check_gain("gamma", self.gamma, allowed_ndim=(0, 1, 2))
        check_gain("k_theta", self.k_theta, strict=False, allowed_ndim=(0,))
        _check_model(self)

    def check_dims(self, n, p):
        _check_model_dims(self, n, p)
        for name in ("lam", "kd"):
            check_dim(name, getattr(self, name), n)
        check_dim("gamma", self.gamma, p)

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return state

    def cl_gain(self, state):
        return gain_matrix(self.gamma, state.shape[-1])

    def reference(self, q, dq, des) -> tuple[JointVector, JointVector, JointVector, JointVector]:
        """``(e, s, q_r', q_r'')``."""
        e = des.qd - q
        de = des.dqd - dq
        s = de + self.lam * e
        return e, s, des.dqd + self.lam * e, des.ddqd + self.lam * de

    def regressor(self, q, dq, des) -> Regressor:
        """``Y(q, q', q_r', q_r'')`` from the model's structure."""
        _, _, v, a = self.reference(q, dq, des)
        return self.model.slotine_li_regressor(q, dq, v, a)

    def control(self, t, state, meas, des, filters, cl):
        _, s, v, a = self.reference(meas.q, meas.dq, des)
        Y = self.model.slotine_li_regressor(meas.q, meas.dq, v, a)
        tau = Y @ state + self.kd * s
        d_theta_hat = gain_apply(self.gamma, Y.T @ s + self.k_theta * cl(state))
        return tau, d_theta_hat

    def error_vector(self, state, q, dq, des, theta):
        e, s, _, _ = self.reference(q, dq, des)
        return jnp.concatenate([e, s, theta - state])

    def kappa(self, m1, m2, n, p):
        return _kappa(self.kd * self.lam, n, _inverse_range(self.gamma, p), m1, m2)


class ICLState(eqx.Module):
    """ICL's internal state: the estimate and two ``n x p`` regressor filters.

    ``Z1' = beta (W1(q, q') - Z1)``, ``Z1(0) = W1(q0, q'(0))``, with ``W1 theta = M(q) q'``;
    ``Z2' = beta (W2(q, q') - Z2)``, ``Z2(0) = 0``, with ``W2 theta = -M'(q) q' + C(q, q') q' + G(q) + F(q')``.
    """

    theta_hat: ParamVector
    Z1: Regressor
    Z2: Regressor


def _check_model(ctrl):
    if ctrl.model is not None and not isinstance(ctrl.model, AbstractSystem):
        raise ValueError(f"{type(ctrl).__name__}.model must be an AbstractSystem, got {type(ctrl.model).__name__}")


def _check_model_dims(ctrl, n, p):
    name = type(ctrl).__name__
    if ctrl.model is None:
        raise ValueError(
            f"{name} needs model=<an AbstractSystem with the plant's structure> (its theta is ignored): "
            "the controller is never given the plant"
        )
    if ctrl.model.n != n or ctrl.model.p != p:
        raise ValueError(f"{name}.model has (n, p) = ({ctrl.model.n}, {ctrl.model.p}), the plant ({n}, {p})")


class ICL(AbstractGradientCL):
    """Concurrent learning with the actual-state filtered regressor (integral CL, Parikh,
    Kamalapurkar and Dixon 2019), on the FSFB torque and gradient term::

        tau = Y_d th + K_p e + K_r r + v_r;   th' = Gamma [Y_d^T r + k_theta sum Y_i^T (U_i - Y_i th)]
        U_i = tau_f(t_i),   Y_i = Y_f(t_i)   (recorded online, from measured q, q')

    ``Y_f`` is (YfQ) made linear in theta, without acceleration: with ``f = beta exp(-beta t)``,
    ``W1 theta = M(q) q'`` and ``W2 theta = -M'(q) q' + C(q, q') q' + G(q) + F(q')`` (regressors by
    ``jax.jacfwd`` in theta), ``Y_f = f * (d/dt W1) + f * W2``, i.e.::

        Y_f theta = -beta (f*[M q']) + beta M(q) q' - beta e^{-beta t} M(q0) q'(0) + f*[-M' q' + C q' + G + F q']
        Y_f = beta (W1(q, q') - Z1) + Z2

    with the filters of ``ICLState`` (``Z1`` starts at ``W1(q0, q'(0))``, which carries the
    ``e^{-beta t} M(q0) q'(0)`` term: the identity ``tau_f = Y_f theta`` then holds with any
    ``q'(0)``, not only under Assumption 1). Along a run ``U_i = Y_i theta`` exactly (up to
    integration error), unlike the desired-state stack ``Y_df(t_i)``.

    ``model``: an ``AbstractSystem`` used only for its structure (``M``, ``C``, ``G``, ``F`` as
    functions of theta); its ``theta`` is ignored (the regressors are Jacobians in theta taken
    at 0). It is required (``check_dims`` raises without it); pass the plant's system class with
    any parameters, e.g. ``ICL(model=clx.systems.TwoLinkPlanar())``.

    The stack's ``lambda_min(sum Y_i^T Y_i)`` is NOT known before the run for this law: the
    ``Y_i`` depend on the measured trajectory. ``Solution.lambda_min_stack`` is computed from the
    recorded stack after the run. ``lambda_d`` (used only by the ``k_n2`` damping, 0 by
    default) is taken over the active window, whose not-yet-recorded entries still hold the
    offline ``Y_df(t_i)``.
    """

    alpha: Array = eqx.field(converter=as_float_array, default=2.0)
    kp: Array = eqx.field(converter=as_float_array, default=20.0)
    kr: Array = eqx.field(converter=as_float_array, default=20.0)
    gamma: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=1.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)
    kn1: Array = eqx.field(converter=as_float_array, default=0.0)
    kn2: Array = eqx.field(converter=as_float_array, default=0.0)
    rho1: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))
    rho2: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))
    model: AbstractSystem | None = None

    needs_model: ClassVar[bool] = True
    theorem: ClassVar[str | None] = None

    def __check_init__(self):
        _check_model(self)

    def check_dims(self, n, p):
        _check_model_dims(self, n, p)
        self._check_gain_dims(n, p)

    def regressors(self, q, dq) -> tuple[Regressor, Regressor]:
        """``(W1, W2)`` with ``W1 theta = M(q) q'``, ``W2 theta = -M'(q) q' + C(q,q') q' + G(q) + F(q')``."""

        def w1(m):
            return m.M(q) @ dq

        def w2(m):
            Mdot = jax.jvp(m.M, (q,), (dq,))[1]
            return -Mdot @ dq + m.C(q, dq) @ dq + m.G(q) + m.F(dq)

        return theta_jacobian(self.model, w1), theta_jacobian(self.model, w2)

    def filtered_regressor(self, state: ICLState, q, dq) -> Regressor:
        """``Y_f = beta (W1(q, q') - Z1) + Z2``."""
        W1, _ = self.regressors(q, dq)
        return self.beta * (W1 - state.Z1) + state.Z2

    def init(self, meas, des, theta_hat0):
        W1, W2 = self.regressors(meas.q, meas.dq)
        return ICLState(theta_hat=theta_hat0, Z1=W1, Z2=jnp.zeros_like(W2))

    def theta_hat(self, state, meas, des):
        return state.theta_hat

    def cl_gain(self, state):
        return ICLState(theta_hat=gain_matrix(self.gamma, state.theta_hat.shape[-1]), Z1=None, Z2=None)

    def control(self, t, state, meas, des, filters, cl):
        tau, d_theta_hat = self._law(state.theta_hat, meas, des, cl)
        W1, W2 = self.regressors(meas.q, meas.dq)
        return tau, ICLState(theta_hat=d_theta_hat, Z1=self.beta * (W1 - state.Z1), Z2=self.beta * (W2 - state.Z2))

    def record_regressor(self, state, filters, meas: Measurement):
        return self.filtered_regressor(state, meas.q, meas.dq)

    def error_vector(self, state, q, dq, des, theta):
        return self._error_vector(state.theta_hat, q, dq, des, theta)


class AccelCL(_AbstractEstimateStateGradientCL):
    """Acceleration-based concurrent learning (Chowdhary and Johnson 2011's setting: the
    acceleration is measured), on the FSFB torque and gradient term::

        tau = Y_d th + K_p e + K_r r + v_r;   th' = Gamma [Y_d^T r + k_theta sum Y_i^T (U_i - Y_i th)]
        Y_i = Y(q, q', q'')(t_i),   U_i = tau(t_i)   (measured acceleration, raw torque)

    so every entry satisfies ``U_i = Y_i theta`` exactly, and the CL term has no floor. Which
    instants are kept is the stack's recording policy: run it with
    ``clx.Stack(times=<candidates>, policy=clx.stacks.SingularValueMax(), capacity=N)``
    (``configs/baseline_accel_cl.yaml``). With the fixed stack it records at the fixed instants.
    """

    alpha: Array = eqx.field(converter=as_float_array, default=2.0)
    kp: Array = eqx.field(converter=as_float_array, default=20.0)
    kr: Array = eqx.field(converter=as_float_array, default=20.0)
    gamma: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=1.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)
    kn1: Array = eqx.field(converter=as_float_array, default=0.0)
    kn2: Array = eqx.field(converter=as_float_array, default=0.0)
    rho1: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))
    rho2: Array = eqx.field(converter=as_float_array, default=(1.0, 1.0))

    uses_acceleration: ClassVar[bool] = True
    theorem: ClassVar[str | None] = None

    def cl_gain(self, state):
        return gain_matrix(self.gamma, state.shape[-1])

    def record(self, state, event: RecordEvent) -> StackEntry:
        return StackEntry(Y=event.Y_measured, U=event.tau, rho=self.record_value(event.meas, without_rate(event.des)))
