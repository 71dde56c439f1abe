"""The built-in arms: the two-link planar arm (hand-written dynamics, the DCAL test bed), and the
two-link vertical and three-link planar arms defined by their physics (dynamics by autodiff)."""

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ._lagrangian import AbstractLagrangianSystem
from .._misc import as_float_array, cos, sin
from ._system import AbstractSystem
from ._check import construction_check
from .._types import ParamVector


class TwoLinkPlanar(AbstractSystem):
    """Two-link planar direct-drive arm in a horizontal plane (``G = 0``).

    ``theta = (p1, p2, p3, fd1, fd2)``, default ``(3.473, 0.196, 0.242, 5.3, 1.1)``
    (kg m^2, kg m^2, kg m^2, N m s, N m s), the test bed used across the DCAL literature::

        M = [[p1 + 2 p3 c2, p2 + p3 c2], [p2 + p3 c2, p2]]
        C = [[-p3 s2 q2', -p3 s2 (q1' + q2')], [p3 s2 q1', 0]]
        F_d = diag(fd1, fd2)
    """

    theta: ParamVector = eqx.field(converter=as_float_array, default=(3.473, 0.196, 0.242, 5.3, 1.1))

    def __check_init__(self):
        if self.theta.shape[-1:] != (5,):
            raise ValueError(f"TwoLinkPlanar.theta must have 5 entries (p1, p2, p3, fd1, fd2), got shape {self.theta.shape}")

    @property
    def n(self) -> int:
        return 2

    def M(self, q):
        p1, p2, p3 = self.theta[0], self.theta[1], self.theta[2]
        c2 = cos(q[1])
        return jnp.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2 + 0.0 * c2]])

    def C(self, q, dq):
        p3 = self.theta[2]
        s2 = sin(q[1])
        return jnp.array(
            [[-p3 * s2 * dq[1], -p3 * s2 * (dq[0] + dq[1])], [p3 * s2 * dq[0], 0.0 * s2]]
        )

    def G(self, q):
        return jnp.zeros_like(q)

    def F(self, dq):
        return self.theta[3:5] * dq

    def slotine_li_regressor(self, q, dq, v, a):
        c2, s2 = cos(q[1]), sin(q[1])
        zero = jnp.zeros_like(c2)
        row1 = jnp.stack(
            [a[0], a[1], c2 * (2 * a[0] + a[1]) - s2 * (dq[1] * v[0] + (dq[0] + dq[1]) * v[1]), v[0], zero]
        )
        row2 = jnp.stack([zero, a[0] + a[1], c2 * a[0] + s2 * dq[0] * v[0], zero, v[1]])
        return jnp.stack([row1, row2])


def pelican_theta(m1=6.5225, m2=2.0458, l1=0.26, lc1=0.0983, lc2=0.0229, I1=0.1213, I2=0.0116, g=9.81,
                   fv1=2.288, fv2=0.175):
    return (
        m1 * lc1**2 + m2 * (l1**2 + lc2**2) + I1 + I2,
        m2 * l1 * lc2,
        m2 * lc2**2 + I2,
        g * (m1 * lc1 + m2 * l1),
        g * m2 * lc2,
        fv1,
        fv2,
    )


class TwoLinkVertical(AbstractLagrangianSystem):
    """Two-link direct-drive arm in a vertical plane, with gravity and viscous friction.

    Joint angles from the downward vertical (``q = 0``: hanging, the stable equilibrium);
    ``q2`` relative to link 1. Masses ``m_i``, lengths ``l_i``, distances to the centres of mass
    ``lc_i``, centroidal inertias ``I_i``, gravity ``g``, viscous friction ``fv_i``. Lumped::

        theta = (m1 lc1^2 + m2 (l1^2 + lc2^2) + I1 + I2,   # kg m^2
                 m2 l1 lc2,                                 # kg m^2
                 m2 lc2^2 + I2,                             # kg m^2
                 g (m1 lc1 + m2 l1),                        # N m
                 g m2 lc2,                                  # N m
                 fv1, fv2)                                  # N m s

        M = [[th1 + 2 th2 c2, th3 + th2 c2], [th3 + th2 c2, th3]]
        P = -th4 cos q1 - th5 cos(q1 + q2)       (G = dP/dq)
        F = (th6 q1', th7 q2')

    Default values from the Pelican prototype arm (Kelly, Santibanez, Loria, *Control of Robot
    Manipulators in Joint Space*, Springer 2005, ch. 5): ``m = (6.5225, 2.0458)`` kg,
    ``l1 = 0.26`` m, ``lc = (0.0983, 0.0229)`` m, ``I = (0.1213, 0.0116)`` kg m^2,
    ``fv = (2.288, 0.175)`` N m s, ``g = 9.81`` m/s^2, i.e.
    ``theta = (0.3353, 0.01218, 0.01267, 11.51, 0.4596, 2.288, 0.175)``. The Pelican's Coulomb
    friction is left out (discontinuous in ``dq``). ``C`` and the regressor are derived by autodiff.
    """

    theta: ParamVector

    theta_names: ClassVar[tuple[str, ...]] = ("th1", "th2", "th3", "th4", "th5", "fv1", "fv2")

    def __init__(self, theta=None, *, check: bool = True):
        self.theta = as_float_array(pelican_theta() if theta is None else theta)
        if check:
            construction_check(self)

    @property
    def n(self) -> int:
        return 2

    def mass_matrix(self, q, theta):
        c2 = jnp.cos(q[1])
        m11 = theta[0] + 2.0 * theta[1] * c2
        m12 = theta[2] + theta[1] * c2
        return jnp.stack([jnp.stack([m11, m12]), jnp.stack([m12, theta[2] + 0.0 * c2])])

    def potential_energy(self, q, theta):
        return -theta[3] * jnp.cos(q[0]) - theta[4] * jnp.cos(q[0] + q[1])

    def friction_torque(self, dq, theta):
        return theta[5:7] * dq


def three_link_lumped(m, l, lc, I, fv) -> tuple[float, ...]:
    """``theta`` of ``ThreeLinkPlanar`` from link masses, lengths, centre-of-mass distances,
    centroidal inertias and viscous friction coefficients (3 each)."""
    m1, m2, m3 = m
    l1, l2, _ = l
    lc1, lc2, lc3 = lc
    I1, I2, I3 = I
    return (
        I1 + I2 + I3 + m1 * lc1**2 + m2 * (l1**2 + lc2**2) + m3 * (l1**2 + l2**2 + lc3**2),
        I2 + I3 + m2 * lc2**2 + m3 * (l2**2 + lc3**2),
        I3 + m3 * lc3**2,
        m2 * l1 * lc2 + m3 * l1 * l2,
        m3 * l1 * lc3,
        m3 * l2 * lc3,
        *fv,
    )


THREE_LINK_DEFAULT = dict(
    m=(3.0, 2.0, 1.0),
    l=(0.5, 0.4, 0.3),
    lc=(0.25, 0.2, 0.15),
    I=(0.25, 0.12, 0.06),
    fv=(2.0, 1.0, 0.5),
)


class ThreeLinkPlanar(AbstractLagrangianSystem):
    """Three-link planar arm in a horizontal plane (``G = 0``), viscous friction.

    Relative joint angles ``q = (q1, q2, q3)``; links with masses ``m_i``, lengths ``l_i``,
    centre-of-mass distances ``lc_i`` and centroidal inertias ``I_i``. Lumped parameters::

        a1 = I1 + I2 + I3 + m1 lc1^2 + m2 (l1^2 + lc2^2) + m3 (l1^2 + l2^2 + lc3^2)
        a2 = I2 + I3 + m2 lc2^2 + m3 (l2^2 + lc3^2)
        a3 = I3 + m3 lc3^2
        a4 = m2 l1 lc2 + m3 l1 l2,   a5 = m3 l1 lc3,   a6 = m3 l2 lc3            (kg m^2)
        theta = (a1, ..., a6, fv1, fv2, fv3)                                      (fv: N m s)

        M11 = a1 + 2 a4 c2 + 2 a5 c23 + 2 a6 c3    M12 = a2 + a4 c2 + a5 c23 + 2 a6 c3
        M13 = a3 + a5 c23 + a6 c3                  M22 = a2 + 2 a6 c3
        M23 = a3 + a6 c3                           M33 = a3

    Default (illustrative values of the order of the planar 3-DOF arms of the adaptive-control
    literature): ``m = (3, 2, 1)`` kg, ``l = (0.5, 0.4, 0.3)`` m, ``lc = l / 2``, centroidal
    inertias ``I = (0.25, 0.12, 0.06)`` kg m^2 (links carrying their actuators: more rotational inertia than bare rods),
    friction ``fv = (2, 1, 0.5)`` N m s, i.e.
    ``theta = (1.63, 0.4425, 0.0825, 0.4, 0.075, 0.06, 2, 1, 0.5)``. With bare uniform rods
    (``I = m l^2 / 12``) ``M`` is nearly singular in folded poses, and the +-20 % perturbations of
    the lumped ``theta`` that Monte Carlo configs draw make it indefinite for about 1 sample in 8;
    with these inertias ``m1 = 0.037`` and none of 10,000 such draws is. ``three_link_lumped``
    computes ``theta`` for other values. ``C`` and the regressor are derived by autodiff.
    """

    theta: ParamVector

    theta_names: ClassVar[tuple[str, ...]] = ("a1", "a2", "a3", "a4", "a5", "a6", "fv1", "fv2", "fv3")

    def __init__(self, theta=None, *, check: bool = True):
        self.theta = as_float_array(three_link_lumped(**THREE_LINK_DEFAULT) if theta is None else theta)
        if check:
            construction_check(self)

    @property
    def n(self) -> int:
        return 3

    def mass_matrix(self, q, theta):
        a1, a2, a3, a4, a5, a6 = (theta[i] for i in range(6))
        c2, c3, c23 = jnp.cos(q[1]), jnp.cos(q[2]), jnp.cos(q[1] + q[2])
        m11 = a1 + 2.0 * a4 * c2 + 2.0 * a5 * c23 + 2.0 * a6 * c3
        m12 = a2 + a4 * c2 + a5 * c23 + 2.0 * a6 * c3
        m13 = a3 + a5 * c23 + a6 * c3
        m22 = a2 + 2.0 * a6 * c3
        m23 = a3 + a6 * c3
        m33 = a3 + 0.0 * c3
        return jnp.stack([jnp.stack([m11, m12, m13]), jnp.stack([m12, m22, m23]), jnp.stack([m13, m23, m33])])

    def potential_energy(self, q, theta):
        return jnp.zeros((), q.dtype)

    def friction_torque(self, dq, theta):
        return theta[6:9] * dq
