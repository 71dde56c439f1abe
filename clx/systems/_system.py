"""Euler-Lagrange plants: M(q) q'' + C(q, q') q' + G(q) + F(q') = tau, linear in theta."""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._linalg import spd_solve
from .._caches import BoundedCache
from .._types import Array, Float, InertiaMatrix, JointVector, ParamVector, Regressor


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


def theta_jacobian(system: AbstractSystem, fn) -> Array:
    """The regressor ``W`` of a function linear in theta, ``W theta = fn(system with theta)``, by
    ``jax.jacfwd`` in theta at theta = 0 (the system's own theta is never read, so a law may call
    it on the model it holds). ``fn`` takes the system and returns a vector, e.g. the
    measured-acceleration regressor ``theta_jacobian(model, lambda m: m.dynamics(q, dq, ddq))``
    or ``lambda m: m.M(q) @ dq``."""
    th0 = jnp.zeros(jnp.shape(system.theta)[-1:], jnp.result_type(float))
    return jax.jacfwd(lambda th: fn(eqx.tree_at(lambda s: s.theta, system, th)))(th0)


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


def inertia_basis(system: AbstractSystem, qs) -> tuple[np.ndarray, np.ndarray]:
    """``M(q; theta) = B0(q) + sum_k theta_k B_k(q)`` at the configurations ``qs`` (linear in theta):
    ``B0 = M(q; 0)`` (zero for a linear ``M``) and ``B_k = M(q; e_k) - B0``, with identical
    configurations' bases merged exactly. Returns ``(B0, B)`` of shapes (U, n, n), (U, p, n, n),
    U <= len(qs) distinct bases (for the planar 2-link arm ``M`` depends on ``q2`` alone)."""
    p = system.p
    thetas = jnp.concatenate([jnp.zeros((1, p)), jnp.eye(p)]).astype(jnp.asarray(system.theta).dtype)

    def at(theta):
        sys_ = eqx.tree_at(lambda s: s.theta, system, theta)
        return jax.vmap(sys_.M)(qs)  # (Q, n, n)

    Ms = np.asarray(jax.jit(jax.vmap(at))(thetas))  # (1 + p, Q, n, n)
    rows = np.moveaxis(Ms, 1, 0).reshape(Ms.shape[1], -1)  # (Q, (1 + p) n n)
    rows = np.unique(rows, axis=0)
    n = system.n
    stacked = rows.reshape(-1, 1 + p, n, n)
    return stacked[:, 0], stacked[:, 1:] - stacked[:, :1]


_BASES = BoundedCache("inertia bases by (system structure, num, seed)", 8)


def _basis_key(system: AbstractSystem, num: int, seed: int):
    try:
        leaves, treedef = jax.tree_util.tree_flatten(eqx.tree_at(lambda s: s.theta, system, replace=None),
                                                     is_leaf=lambda x: x is None)
        parts = tuple(np.asarray(x).tobytes() if isinstance(x, (np.ndarray, jax.Array)) else x for x in leaves)
        key = (treedef, parts, int(num), int(seed))
        hash(key)
        return key
    except Exception:  # noqa: BLE001 (an unhashable static field: no caching)
        return None


def _cached_basis(system: AbstractSystem, num: int, seed: int):
    key = _basis_key(system, num, seed)
    if key is not None and key in _BASES:
        return _BASES.get(key)
    basis = inertia_basis(system, jnp.asarray(_joint_samples(system, num, seed)))
    if key is not None:
        _BASES.put(key, basis)
    return basis


def _extreme_eigenvalues(Ms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest eigenvalue of each matrix in ``Ms`` (..., n, n), symmetrised first like
    ``jnp.linalg.eigvalsh``; closed form for n = 1, 2."""
    n = Ms.shape[-1]
    Ms = 0.5 * (Ms + np.swapaxes(Ms, -1, -2))
    if n == 1:
        return Ms[..., 0, 0], Ms[..., 0, 0]
    if n == 2:
        a, b, d = Ms[..., 0, 0], Ms[..., 1, 0], Ms[..., 1, 1]
        mean, half_gap = 0.5 * (a + d), 0.5 * (a - d)
        radius = np.hypot(half_gap, b)
        return mean - radius, mean + radius
    eig = np.linalg.eigvalsh(Ms)
    return eig[..., 0], eig[..., -1]


def inertia_bounds(system: AbstractSystem, num: int = 66049, seed: int = 0, thetas=None):
    """Property 1's ``m1, m2``: extreme eigenvalues of ``M(q)`` over the joint range.

    Computed, not typed in: ``M`` is evaluated on a grid (n <= 2) or at ``num`` random
    configurations plus the range's corners and centre, and the extreme eigenvalues are
    returned. A sampled minimum can only over-estimate the true ``m1``; for the built-in
    two-link arm ``M`` depends on ``q2`` alone and the grid resolves it.
    With ``thetas`` (S, p), returns arrays ``(m1, m2)`` of shape (S,), one per parameter vector.

    ``M`` is linear in ``theta``: its basis at the configurations is computed once per system
    structure (``inertia_basis``, cached), then each ``theta`` costs one combination and the
    eigenvalues of the distinct matrices (closed form for n = 2).
    """
    B0, B = _cached_basis(system, num, seed)
    single = thetas is None
    th = np.asarray(system.theta if single else thetas, float).reshape(-1, system.p)
    m1, m2 = np.empty(len(th)), np.empty(len(th))
    block = max(1, 2**22 // max(1, B.shape[0] * B.shape[2] ** 2))  # memory: block * U * n^2 floats
    for start in range(0, len(th), block):
        part = th[start : start + block]
        Ms = B0[None] + np.einsum("sk,ukij->suij", part, B)
        lo, hi = _extreme_eigenvalues(Ms)
        m1[start : start + block], m2[start : start + block] = lo.min(axis=1), hi.max(axis=1)
    if single:
        return float(m1[0]), float(m2[0])
    return m1, m2
