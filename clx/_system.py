"""Euler-Lagrange plants: M(q) q'' + C(q, q') q' + G(q) + F(q') = tau, linear in theta."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._misc import spd_solve
from ._types import Array, Float, InertiaMatrix, JointVector, ParamVector, Regressor


class AbstractSystem(eqx.Module):
    """An Euler-Lagrange system, linear in its parameter vector ``theta``.

    Subclasses give ``M``, ``C`` (Christoffel form), ``G``, ``F`` (friction torque) and the
    Slotine-Li regressor ``slotine_li_regressor(q, dq, v, a)`` with
    ``Y(q, dq, v, a) theta = M(q) a + C(q, dq) v + G(q) + F(v)``. A system with other
    parameter values is the same type with another ``theta``, so a batch over plants is a vmap.
    """

    theta: eqx.AbstractVar[ParamVector]

    @property
    @abc.abstractmethod
    def n(self) -> int:
        """Degrees of freedom."""

    @property
    def p(self) -> int:
        return self.theta.shape[-1]

    @abc.abstractmethod
    def M(self, q: JointVector) -> InertiaMatrix: ...

    @abc.abstractmethod
    def C(self, q: JointVector, dq: JointVector) -> InertiaMatrix: ...

    @abc.abstractmethod
    def G(self, q: JointVector) -> JointVector: ...

    @abc.abstractmethod
    def F(self, dq: JointVector) -> JointVector: ...

    @abc.abstractmethod
    def slotine_li_regressor(
        self, q: JointVector, dq: JointVector, v: JointVector, a: JointVector
    ) -> Regressor: ...

    def regressor(self, q: JointVector, dq: JointVector, ddq: JointVector) -> Regressor:
        """``Y(q, dq, ddq)`` with ``Y theta = M ddq + C dq + G + F(dq)``."""
        return self.slotine_li_regressor(q, dq, dq, ddq)

    def dynamics(self, q: JointVector, dq: JointVector, ddq: JointVector) -> JointVector:
        """Left-hand side ``M ddq + C dq + G + F(dq)`` from the physical terms."""
        return self.M(q) @ ddq + self.C(q, dq) @ dq + self.G(q) + self.F(dq)

    def forward_dynamics(self, q: JointVector, dq: JointVector, tau: JointVector) -> JointVector:
        """Acceleration produced by torque ``tau``."""
        rhs = tau - self.C(q, dq) @ dq - self.G(q) - self.F(dq)
        return spd_solve(self.M(q), rhs)

    def joint_range(self) -> Float[Array, "n 2"]:
        """Range over which Property 1's bounds m1, m2 are computed (default: one revolution)."""
        return jnp.tile(jnp.array([-jnp.pi, jnp.pi]), (self.n, 1))


def _joint_samples(system: AbstractSystem, num: int, seed: int) -> np.ndarray:
    lo, hi = np.asarray(system.joint_range()).T
    n = system.n
    if n <= 2:
        side = 2 * (int(round(num ** (1 / n))) // 2) + 1  # odd: the grid holds q = 0 and the range ends
        axes = [np.linspace(lo[j], hi[j], side) for j in range(n)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
    rng = np.random.default_rng(seed)
    corners = np.stack(np.meshgrid(*[[lo[j], 0.0, hi[j]] for j in range(n)], indexing="ij"), -1).reshape(-1, n)
    return np.concatenate([corners, lo + (hi - lo) * rng.random((num, n))])


def inertia_bounds(system: AbstractSystem, num: int = 66049, seed: int = 0, thetas=None):
    """Property 1's ``m1, m2``: extreme eigenvalues of ``M(q)`` over the joint range.

    Computed, not typed in: ``M`` is evaluated on a grid (n <= 2) or at ``num`` random
    configurations plus the range's corners and centre, and the extreme eigenvalues are
    returned. A sampled minimum can only over-estimate the true ``m1``; for the built-in
    two-link arm ``M`` depends on ``q2`` alone and the grid resolves it.
    With ``thetas`` (S, p), returns arrays ``(m1, m2)`` of shape (S,), one per parameter vector.
    """
    qs = jnp.asarray(_joint_samples(system, num, seed))

    def extremes(theta):
        sys_ = eqx.tree_at(lambda s: s.theta, system, theta)
        eig = jax.vmap(lambda q: jnp.linalg.eigvalsh(sys_.M(q)))(qs)
        return eig[:, 0].min(), eig[:, -1].max()

    if thetas is None:
        m1, m2 = jax.jit(extremes)(system.theta)
        return float(m1), float(m2)
    m1, m2 = jax.jit(jax.vmap(extremes))(jnp.asarray(thetas))
    return np.asarray(m1), np.asarray(m2)
