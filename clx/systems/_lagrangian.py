"""Euler-Lagrange systems from the functions that define their physics, linear in ``theta``.

``AbstractLagrangianSystem`` derives the dynamics from three functions of ``(state, theta)``:
the inertia matrix ``M(q; theta)``, the potential energy ``P(q; theta)`` and the friction torque
``F(dq; theta)``. ``LagrangianSystem`` (``_lagrangian_system.py``) takes them as callables (a
user's arm); the built-in arms of ``_arms.py`` define them as methods. Everything else is derived
by autodiff:

- ``G(q) = dP/dq``;
- ``C(q, dq)`` in Christoffel form, ``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i``,
  computed from one forward-mode Jacobian ``dM/dq`` as ``C = 1/2 (M' + J - J^T)`` with
  ``M' = sum_i dM/dq_i dq_i`` and ``J = d(M(q) dq)/dq``;
- the Slotine-Li regressor ``Y(q, dq, v, a)``: the Jacobian with respect to ``theta`` of
  ``M a + C(q, dq) v + G + F(v)``, exact because the dynamics are linear in ``theta``.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._misc import is_concrete
from ._system import AbstractSystem
from .._types import InertiaMatrix, JointVector, ParamVector, Scalar


class AbstractLagrangianSystem(AbstractSystem):
    """An Euler-Lagrange system whose ``C``, ``G`` and regressor are derived by autodiff from its
    inertia ``M(q; theta)``, potential energy ``P(q; theta)`` and friction torque ``F(dq; theta)``.

    Subclasses give the three functions of an explicit ``theta`` (so the check can test their
    linearity) and ``n``; ``theta_names`` (optional) fixes the parameter count and names the
    entries in error messages.
    """

    theta: eqx.AbstractVar[ParamVector]

    theta_names: ClassVar[tuple[str, ...] | None] = None

    @abc.abstractmethod
    def mass_matrix(self, q: JointVector, theta: ParamVector) -> InertiaMatrix:
        """``M(q; theta)``, linear in ``theta``."""

    @abc.abstractmethod
    def potential_energy(self, q: JointVector, theta: ParamVector) -> Scalar:
        """``P(q; theta)``, linear in ``theta`` up to a constant; ``G = dP/dq``."""

    @abc.abstractmethod
    def friction_torque(self, dq: JointVector, theta: ParamVector) -> JointVector:
        """``F(dq; theta)``, linear in ``theta``."""

    def __check_init__(self):
        self._check_invariants()

    def _check_invariants(self):
        """``theta`` a non-empty vector (of ``len(theta_names)`` entries for a built-in), the three
        functions returning ``(n, n)``, ``()`` and ``(n,)``, and a joint range ``lo < hi`` per joint."""
        theta = self.theta
        if jnp.ndim(theta) < 1 or jnp.shape(theta)[-1] < 1:
            raise ValueError(f"theta must be a non-empty vector, got shape {jnp.shape(theta)}")
        names = self.theta_names
        if names is not None and theta.shape[-1] != len(names):
            raise ValueError(f"{type(self).__name__}.theta must have {len(names)} entries ({', '.join(names)}), "
                             f"got shape {theta.shape}")
        n, dt = self.n, theta.dtype
        vec = jax.ShapeDtypeStruct((n,), dt)
        th = jax.ShapeDtypeStruct(theta.shape[-1:], dt)
        expected = (("inertia(q, theta)", self.mass_matrix, (n, n)),
                    ("potential(q, theta)", self.potential_energy, ()),
                    ("friction(dq, theta)", self.friction_torque, (n,)))
        for call, fn, shape in expected:
            try:
                out = jax.eval_shape(fn, vec, th)
            except Exception as err:
                raise ValueError(f"{call} failed for a ({n},) vector and theta of shape {th.shape}: {err}") from err
            if getattr(out, "shape", None) != shape:
                raise ValueError(f"{call} must return shape {shape} (n = {n}), got {getattr(out, 'shape', out)}")
        limits = self.joint_range()
        if is_concrete(limits):
            limits = np.asarray(limits)
            if limits.shape != (n, 2) or not np.all(limits[:, 0] < limits[:, 1]):
                raise ValueError(f"joint_range must give (lo < hi) for each of the {n} joints, got {limits.tolist()}")

    # ---- physics for an explicit theta ---------------------------------------------------------
    def _G(self, q, theta):
        return jax.grad(self.potential_energy)(q, theta)

    def _dM(self, q, theta):
        """``dM[k, j, i] = dM_kj / dq_i`` (forward mode, n directions)."""
        return jax.jacfwd(self.mass_matrix)(q, theta)

    def _C(self, q, dq, theta):
        """Christoffel form ``C = 1/2 (M' + J - J^T)``: ``M' = sum_i dM/dq_i dq_i``, ``J_kj = d(M dq)_k / dq_j``."""
        dM = self._dM(q, theta)
        J = jnp.einsum("kbj,b->kj", dM, dq)
        return 0.5 * (dM @ dq + J - J.T)

    def _Cv(self, q, dq, v, theta):
        """``C(q, dq) v = 1/2 (M'(dq) v + M'(v) dq - grad_q(dq^T M v))`` without forming ``C``."""
        dM = self._dM(q, theta)
        return 0.5 * (
            jnp.einsum("kji,i,j->k", dM, dq, v) + jnp.einsum("kji,i,j->k", dM, v, dq) - jnp.einsum("abk,a,b->k", dM, dq, v)
        )

    def _slotine_li_torque(self, theta, q, dq, v, a):
        """``M a + C(q, dq) v + G + F(v)`` for parameters ``theta``."""
        return (self.mass_matrix(q, theta) @ a + self._Cv(q, dq, v, theta) + self._G(q, theta)
                + self.friction_torque(v, theta))

    # ---- AbstractSystem interface --------------------------------------------------------------
    def M(self, q):
        return self.mass_matrix(q, self.theta)

    def C(self, q, dq):
        return self._C(q, dq, self.theta)

    def G(self, q):
        return self._G(q, self.theta)

    def F(self, dq):
        return self.friction_torque(dq, self.theta)

    def slotine_li_regressor(self, q, dq, v, a):
        """``Y(q, dq, v, a) = d/dtheta [M a + C(q, dq) v + G + F(v)]`` by forward mode (exact: the
        torque is linear in ``theta``)."""
        return jax.jacfwd(self._slotine_li_torque)(self.theta, q, dq, v, a)
