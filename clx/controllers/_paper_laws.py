"""The paper's three adaptive laws (Theorems 1-3) and the gradient-CL base its baselines share.

Each is a pure function of what it may measure, written against ``_controller.AbstractController``.
"""

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .. import _linalg as linalg
from ._bounding import appendix_rho1, appendix_rho3
from ._conditions import OFB_BOUNDING_POLYNOMIAL, thm1_gamma
from ._controller import AbstractController, Measurement
from .._misc import as_float_array, check_dim, check_gain, gain_apply, gain_eig_range, gain_matrix, polynomial
from .._types import Array, JointVector, ParamVector, Scalar


def _lyapunov_bounds(position_gain, n, adaptation_gain_inverse_range, m1, m2) -> tuple[Scalar, Scalar]:
    """``(lambda1, lambda2)`` of ``lambda1 |y|^2 <= V <= lambda2 |y|^2``, (lamdasa)/(lamdasb) and
    (gammasOfb0)/(gammasOfb): half the extreme eigenvalues of the position gain, ``M`` and ``Gamma^-1``."""
    kmin, kmax = gain_eig_range(position_gain, n)
    gi_min, gi_max = adaptation_gain_inverse_range
    lam1 = 0.5 * jnp.minimum(jnp.minimum(kmin, m1), gi_min)
    lam2 = 0.5 * jnp.maximum(jnp.maximum(kmax, m2), gi_max)
    return lam1, lam2


def _kappa(position_gain, n, adaptation_gain_inverse_range, m1, m2) -> Scalar:
    lam1, lam2 = _lyapunov_bounds(position_gain, n, adaptation_gain_inverse_range, m1, m2)
    return jnp.sqrt(lam2 / lam1)


def _inverse_range(gain, p):
    gmin, gmax = gain_eig_range(gain, p)
    return 1.0 / gmax, 1.0 / gmin


class AbstractGradientCL(AbstractController):
    """What ``FSFB``, ``NoCL`` and ``ICL`` share: the Theorem-1 torque and gradient term::

        r = e' + alpha e;   tau = Y_d th + K_p e + K_r r + v_r
        v_r = (k_n1 rho_2(|x|)^2 + k_n2 (k_theta N lambda_d rho1_bar)^2) r
        th' = Gamma [Y_d^T r + k_theta sum Y_i^T (U_i - Y_i th)]

    ``rho1``, ``rho2`` are polynomial coefficients ``(c0, c1, ...)`` of the bounding functions.
    The final laws differ in their internal state and in what the stack records.
    """

    alpha: eqx.AbstractVar[Array]
    kp: eqx.AbstractVar[Array]
    kr: eqx.AbstractVar[Array]
    gamma: eqx.AbstractVar[Array]
    kn1: eqx.AbstractVar[Array]
    kn2: eqx.AbstractVar[Array]
    rho1: eqx.AbstractVar[Array]
    rho2: eqx.AbstractVar[Array]

    uses_velocity: ClassVar[bool] = True

    def __check_init__(self):
        for name in ("alpha", "kp", "kr", "beta"):
            check_gain(name, getattr(self, name))
        check_gain("gamma", self.gamma, allowed_ndim=(0, 1, 2))
        for name in ("k_theta", "kn1", "kn2"):
            check_gain(name, getattr(self, name), strict=False, allowed_ndim=(0,))
        for name in ("rho1", "rho2"):
            check_gain(name, getattr(self, name), strict=False, allowed_ndim=(1,))

    def _check_gain_dims(self, n, p):
        for name in ("alpha", "kp", "kr"):
            check_dim(name, getattr(self, name), n)
        check_dim("gamma", self.gamma, p)

    def _errors(self, meas, des):
        e = des.qd - meas.q
        r = des.dqd - meas.dq + self.alpha * e
        return e, r

    def _law(self, theta_hat, meas, des, cl):
        """``(tau, th')`` of the gradient + CL law at the estimate ``theta_hat``."""
        e, r = self._errors(meas, des)
        x_norm = jnp.sqrt(jnp.sum(e**2) + jnp.sum(r**2))
        damping = self.kn1 * polynomial(self.rho2, x_norm) ** 2 + self.kn2 * (
            self.k_theta * cl.size * cl.lambda_d * cl.rho_bar
        ) ** 2
        tau = des.Yd @ theta_hat + self.kp * e + self.kr * r + damping * r
        d_theta_hat = gain_apply(self.gamma, des.Yd.T @ r + self.k_theta * cl(theta_hat))
        return tau, d_theta_hat

    def _error_vector(self, theta_hat, q, dq, des, theta):
        e, r = self._errors(Measurement(q=q, dq=dq), des)
        return jnp.concatenate([e, r, theta - theta_hat])

    def record_value(self, meas, des):
        e, r = self._errors(meas, des)
        return polynomial(self.rho1, jnp.sqrt(jnp.sum(e**2) + jnp.sum(r**2)))

    def kappa(self, m1, m2, n, p):
        return _kappa(self.kp, n, _inverse_range(self.gamma, p), m1, m2)


class _AbstractEstimateStateGradientCL(AbstractGradientCL):
    """What ``FSFB`` and ``NoCL`` share: the law's internal state is the estimate ``theta_hat``
    itself (``ICL`` carries filter states beside it)."""

    def check_dims(self, n, p):
        self._check_gain_dims(n, p)

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return state

    def control(self, t, state, meas, des, filters, cl):
        return self._law(state, meas, des, cl)

    def error_vector(self, state, q, dq, des, theta):
        return self._error_vector(state, q, dq, des, theta)


class FSFB(_AbstractEstimateStateGradientCL):
    """Theorem 1: full-state feedback, gradient + concurrent learning (DCAL-style regressor).

    ``r = e' + alpha e``; ``tau = Y_d th + K_p e + K_r r + v_r``;
    ``v_r = (k_n1 rho_2(|x|)^2 + k_n2 (k_theta N lambda_d rho1_bar)^2) r``;
    ``th' = Gamma Y_d^T r + k_theta Gamma sum Y_i^T (U_i - Y_i th)``.
    ``rho1``, ``rho2`` are polynomial coefficients ``(c0, c1, ...)`` of the bounding functions.
    ``k_theta = 0`` is the no-CL (DCAL) baseline.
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

    theorem: ClassVar[str | None] = "thm1"

    def cl_gain(self, state):
        return gain_matrix(self.gamma, state.shape[-1])

    def residual_lemma(self, state, q, dq, des, constants, zeta_d1):
        """(OmegaBoundFsfb): ``|Omega| <= rho1(|x|) |r|``, ``x = (e, r)``; the law's ``rho1`` and the
        appendix's (``appendix_rho1``)."""
        e, r = self._errors(Measurement(q=q, dq=dq), des)
        s = jnp.sqrt(jnp.sum(e**2) + jnp.sum(r**2))
        c0, c1 = appendix_rho1(constants, alpha=self.alpha, beta=self.beta, zeta_d1=zeta_d1)
        return jnp.linalg.norm(r), polynomial(self.rho1, s), c0 + c1 * s

    def lyapunov(self, state, q, dq, des, theta, system, cl, tau):
        """(Vfsfb) ``V = e^T K_p e / 2 + r^T M r / 2 + th~^T Gamma^-1 th~ / 2`` and the terms of (V01_sil)
        after Property 2 (``r^T (M'/2 - C) r = 0``): ``-alpha e^T K_p e``, ``-r^T K_r r``, ``r^T W~``
        (``W~ = M (q_d'' + alpha e') + C (q_d' + alpha e) + G + F - Y_d theta``), ``-r^T v_r`` (``v_r``:
        what ``tau`` holds beyond ``Y_d th + K_p e + K_r r``), ``-k_theta th~^T A th~`` and the cross
        term ``-k_theta th~^T sum Y_i^T Omega_i`` that (boundYdfS) bounds by the current ``|r|``; and
        (VdotUpper)'s bound ``-gamma |y|^2`` with ``lambda_min`` of the active stack (NaN: ``gamma <= 0``)."""
        e, r = self._errors(Measurement(q=q, dq=dq), des)
        de = des.dqd - dq
        th = theta - state
        M = system.M(q)
        W = M @ (des.ddqd + self.alpha * de) + system.C(q, dq) @ (des.dqd + self.alpha * e) + system.G(q) + system.F(dq)
        v_r = tau - (des.Yd @ state + self.kp * e + self.kr * r)
        gamma = gain_matrix(self.gamma, th.shape[-1])
        V = 0.5 * e @ (self.kp * e) + 0.5 * r @ M @ r + 0.5 * th @ jnp.linalg.solve(gamma, th)
        terms = dict(
            position=-(self.alpha * e) @ (self.kp * e),
            damping=-r @ (self.kr * r),
            model_residual=r @ (W - des.Yd @ theta),
            robust=-r @ v_r,
            cl_decrease=-self.k_theta * th @ cl.A @ th,
            cl_residual=-self.k_theta * th @ (cl.b - cl.A @ theta),
        )
        gamma_t = thm1_gamma(alpha=self.alpha, kp=self.kp, kr=self.kr, kn1=self.kn1, k_theta=self.k_theta,
                             kn2=self.kn2, stack_lambda_min=linalg.eigvalsh(cl.A)[0])
        y2 = e @ e + r @ r + th @ th
        return V, terms, jnp.where(gamma_t > 0, -gamma_t * y2, jnp.nan)

    def envelope_rate(self, m1, m2, n, p, stack_lambda_min):
        """(th01)'s envelope rate ``gamma / (2 lambda2)`` (``clx.controllers.thm1_gamma``); NaN when
        ``gamma <= 0``: (kn01) or (kn02) fails, e.g. ``k_n1 = 0`` or ``k_n2 = 0``."""
        gamma = thm1_gamma(alpha=self.alpha, kp=self.kp, kr=self.kr, kn1=self.kn1, k_theta=self.k_theta,
                           kn2=self.kn2, stack_lambda_min=stack_lambda_min)
        _, lam2 = _lyapunov_bounds(self.kp, n, _inverse_range(self.gamma, p), m1, m2)
        return jnp.where(gamma > 0, gamma / (2.0 * lam2), jnp.nan)


class SurrogateState(eqx.Module):
    """Internal state of an output-feedback law: velocity-surrogate filter ``w`` and integral ``psi``."""

    w: JointVector
    psi: ParamVector


class CompositeState(eqx.Module):
    w: JointVector
    psi: ParamVector
    P: Array


class _AbstractOFB(AbstractController):
    """Shared pieces of the two output-feedback laws: surrogate ``e_f = w - k e`` and torque
    ``tau = Y_d th - k K_s e_f + K_s e``. ``k``, ``K_s`` may be given directly or computed with
    ``clx.controllers.ofb_gains`` from the gain conditions of Theorems 2 and 3."""

    k: eqx.AbstractVar[Array]
    ks: eqx.AbstractVar[Array]
    alpha1: eqx.AbstractVar[Array]
    alpha2: eqx.AbstractVar[Array]
    alpha3: eqx.AbstractVar[Array]

    uses_velocity: ClassVar[bool] = False
    needs_regressor_rate: ClassVar[bool] = True

    def _check_surrogate_gains(self):
        for name in ("k", "ks", "alpha1", "alpha2", "alpha3", "beta"):
            check_gain(name, getattr(self, name))
        check_gain("k_theta", self.k_theta, strict=False, allowed_ndim=(0,))

    def check_dims(self, n, p):
        for name in ("k", "ks", "alpha1", "alpha2", "alpha3"):
            check_dim(name, getattr(self, name), n)

    def _surrogate(self, w, meas, des):
        e = des.qd - meas.q
        e_f = w - self.k * e
        dw = -(self.alpha3 + self.k * self.alpha2) * e_f - (self.k * self.alpha1 - self.alpha2) * e
        return e, e_f, dw

    def _torque(self, theta_hat, e, e_f, des):
        return des.Yd @ theta_hat - self.k * self.ks * e_f + self.ks * e

    def error_vector(self, state, q, dq, des, theta):
        e = des.qd - q
        e_f = state.w - self.k * e
        eta = des.dqd - dq + self.alpha1 * e + self.alpha2 * e_f
        th = self.theta_hat(state, Measurement(q=q, dq=None), des)
        return jnp.concatenate([e, e_f, eta, theta - th])

    def residual_lemma(self, state, q, dq, des, constants, zeta_d1):
        """(OmegaOfb): ``|Omega| <= rho3(|z|) |z|``, ``z = (e, e_f, eta)``; ``rho3 = 1 + |z|`` (the
        gain-condition facts' reading) and the appendix's (``appendix_rho3``)."""
        n = q.shape[-1]
        s = jnp.linalg.norm(self.error_vector(state, q, dq, des, jnp.zeros_like(self.theta_hat(
            state, Measurement(q=q, dq=None), des)))[: 3 * n])
        c0, c1 = appendix_rho3(constants, alpha1=self.alpha1, alpha2=self.alpha2, beta=self.beta, zeta_d1=zeta_d1)
        return s, polynomial(jnp.asarray(OFB_BOUNDING_POLYNOMIAL), s), c0 + c1 * s


class OFBGradient(_AbstractOFB):
    """Theorem 2: output feedback, gradient + CL, run in its velocity-free form (thetaGradOfb)::

        th   = Gamma Y_d^T e + psi
        psi' = Gamma [Y_d^T (alpha1 e + alpha2 e_f) - (d/dt Y_d)^T e + k_theta sum Y_i^T (U_i - Y_i th)]
        psi(0) = th(0) - Gamma Y_d(0)^T e(0)
    """

    k: Array = eqx.field(converter=as_float_array, default=5.0)
    ks: Array = eqx.field(converter=as_float_array, default=20.0)
    alpha1: Array = eqx.field(converter=as_float_array, default=2.0)
    alpha2: Array = eqx.field(converter=as_float_array, default=1.0)
    alpha3: Array = eqx.field(converter=as_float_array, default=1.0)
    gamma: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=1.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)

    theorem: ClassVar[str | None] = "thm2"

    def __check_init__(self):
        self._check_surrogate_gains()
        check_gain("gamma", self.gamma, allowed_ndim=(0, 1, 2))

    def check_dims(self, n, p):
        super().check_dims(n, p)
        check_dim("gamma", self.gamma, p)

    def init(self, meas, des, theta_hat0):
        e0 = des.qd - meas.q
        return SurrogateState(w=self.k * e0, psi=theta_hat0 - gain_apply(self.gamma, des.Yd.T @ e0))

    def theta_hat(self, state, meas, des):
        e = des.qd - meas.q
        return gain_apply(self.gamma, des.Yd.T @ e) + state.psi

    def cl_gain(self, state):
        return SurrogateState(w=None, psi=gain_matrix(self.gamma, state.psi.shape[-1]))

    def control(self, t, state, meas, des, filters, cl):
        e, e_f, dw = self._surrogate(state.w, meas, des)
        th = gain_apply(self.gamma, des.Yd.T @ e) + state.psi
        dpsi = gain_apply(
            self.gamma,
            des.Yd.T @ (self.alpha1 * e + self.alpha2 * e_f) - des.dYd.T @ e + self.k_theta * cl(th),
        )
        return self._torque(th, e, e_f, des), SurrogateState(w=dw, psi=dpsi)

    def theta_hat_rate(self, theta_hat, eta, des, filters, cl):
        """Derivative form (dotThetaGrad), ``Gamma Y_d^T eta + CL``: analysis only (needs ``eta``)."""
        return gain_apply(self.gamma, des.Yd.T @ eta + self.k_theta * cl(theta_hat))

    def kappa(self, m1, m2, n, p):
        return _kappa(self.ks, n, _inverse_range(self.gamma, p), m1, m2)

    def envelope_rate(self, m1, m2, n, p, stack_lambda_min):
        """NaN: (th02)'s ``gamma_1 = min(min(alpha) - 1/(4 k_n3), k_theta lambda_ - 1/(4 k_n2))`` needs the
        damping numbers ``k_n2``, ``k_n3`` that (gradGains0)/(gradGains) turned into ``k`` and ``K_s``; the
        law holds only ``k`` and ``K_s``, which do not determine them, so it claims no rate of its own."""
        return jnp.full((), jnp.nan, jnp.result_type(float))


class OFBComposite(_AbstractOFB):
    """Theorem 3: output feedback, composite (least-squares) + CL, velocity-free form::

        eps  = tau_f - Y_df th;   P' = -P Y_df^T Y_df P
        th   = P Y_d^T e + psi
        psi' = P Y_df^T eps + P Y_d^T (alpha1 e + alpha2 e_f) + P Y_df^T Y_df P Y_d^T e
               - P (d/dt Y_d)^T e + k_theta P sum Y_i^T (U_i - Y_i th)
        psi(0) = th(0) - P(0) Y_d(0)^T e(0)

    (The paper's (thetaCompOfb) prints its second integral twice; it appears once here.)
    ``P0`` is a scalar (times identity), a diagonal or a symmetric positive-definite matrix.
    """

    k: Array = eqx.field(converter=as_float_array, default=5.0)
    ks: Array = eqx.field(converter=as_float_array, default=20.0)
    alpha1: Array = eqx.field(converter=as_float_array, default=2.0)
    alpha2: Array = eqx.field(converter=as_float_array, default=1.0)
    alpha3: Array = eqx.field(converter=as_float_array, default=1.0)
    P0: Array = eqx.field(converter=as_float_array, default=5.0)
    k_theta: Array = eqx.field(converter=as_float_array, default=1.0)
    beta: Array = eqx.field(converter=as_float_array, default=5.0)

    theorem: ClassVar[str | None] = "thm3"

    def __check_init__(self):
        self._check_surrogate_gains()
        check_gain("P0", self.P0, allowed_ndim=(0, 1, 2))

    def check_dims(self, n, p):
        super().check_dims(n, p)
        check_dim("P0", self.P0, p)

    def _P0(self, p, dtype):
        if jnp.ndim(self.P0) == 2:
            return self.P0.astype(dtype)
        return jnp.diag(jnp.broadcast_to(self.P0, (p,)).astype(dtype))

    def init(self, meas, des, theta_hat0):
        e0 = des.qd - meas.q
        P = self._P0(theta_hat0.shape[0], theta_hat0.dtype)
        return CompositeState(w=self.k * e0, psi=theta_hat0 - P @ des.Yd.T @ e0, P=P)

    def theta_hat(self, state, meas, des):
        e = des.qd - meas.q
        return state.P @ (des.Yd.T @ e) + state.psi

    def cl_gain(self, state):
        return CompositeState(w=None, psi=state.P, P=None)

    def control(self, t, state, meas, des, filters, cl):
        e, e_f, dw = self._surrogate(state.w, meas, des)
        P, Ydf = state.P, filters.Y_df
        PYde = P @ (des.Yd.T @ e)
        th = PYde + state.psi
        eps = filters.tau_f - Ydf @ th
        dpsi = P @ (
            Ydf.T @ eps
            + des.Yd.T @ (self.alpha1 * e + self.alpha2 * e_f)
            + Ydf.T @ (Ydf @ PYde)
            - des.dYd.T @ e
            + self.k_theta * cl(th)
        )
        dP = -P @ Ydf.T @ Ydf @ P
        return self._torque(th, e, e_f, des), CompositeState(w=dw, psi=dpsi, P=dP)

    def theta_hat_rate(self, theta_hat, P, eta, des, filters, cl):
        """Derivative form (dotThetaComp), ``P Y_df^T eps + P Y_d^T eta + k_theta P CL``: analysis only."""
        eps = filters.tau_f - filters.Y_df @ theta_hat
        return P @ (filters.Y_df.T @ eps + des.Yd.T @ eta + self.k_theta * cl(theta_hat))

    def kappa(self, m1, m2, n, p):
        """Constant of a Theorem-2-style bound with ``P(0)`` in place of ``Gamma``. Theorem 3 claims
        no exponential bound (``P^{-1}`` grows), so this is a reference value only."""
        return _kappa(self.ks, n, _inverse_range(self.P0, p), m1, m2)
