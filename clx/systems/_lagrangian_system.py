"""``LagrangianSystem``: a user's Euler-Lagrange system given by its inertia, potential and
friction functions (the derivation is ``AbstractLagrangianSystem``'s), checked at construction."""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._lagrangian import AbstractLagrangianSystem
from .._misc import as_float_array
from ._check import construction_check
from .._types import Array, Float, ParamVector

_MAX_INFERRED_DOF = 16


def _infer_dof(inertia: Callable, theta: Array) -> int:
    """Degrees of freedom from the inertia function: the ``n`` for which ``inertia`` accepts a
    ``(n,)`` vector and returns an ``(n, n)`` matrix (shape evaluation only, nothing is computed)."""
    th = jax.ShapeDtypeStruct(theta.shape[-1:], theta.dtype)
    for n in range(1, _MAX_INFERRED_DOF + 1):
        try:
            out = jax.eval_shape(inertia, jax.ShapeDtypeStruct((n,), theta.dtype), th)
        except Exception:
            continue
        if getattr(out, "shape", None) == (n, n):
            return n
    raise ValueError(
        "could not infer the degrees of freedom: inertia(q, theta) returned no (n, n) matrix for a "
        f"(n,) vector q with n <= {_MAX_INFERRED_DOF}; pass n=... explicitly"
    )


class LagrangianSystem(AbstractLagrangianSystem):
    """An Euler-Lagrange system defined by its inertia, potential and friction, linear in ``theta``.

    ``inertia(q, theta) -> (n, n)``: the inertia matrix ``M(q; theta)``.
    ``potential(q, theta) -> ()``: optional potential energy; ``G = dP/dq`` (zero if omitted).
    ``friction(dq, theta) -> (n,)``: optional friction torque (zero if omitted).
    ``theta``: the true parameter vector, an array field (so a batch of plants is a vmap).
    ``n``: degrees of freedom, inferred from ``inertia`` when omitted.
    ``joint_range``: optional ``((lo, hi), ...)`` per joint, used for Property 1's bounds and for
    the states sampled by ``check`` (default one revolution, ``(-pi, pi)``).
    ``check``: run ``clx.systems.check`` at construction (skipped when ``theta`` is traced, e.g.
    inside ``jax.vmap``/``jit``). A system that fails is refused with a ``ValueError``.

    All three functions must be linear in ``theta`` (``M`` and ``F`` exactly, ``P`` up to a
    ``theta``-independent constant). Define them at module level: the check and the compiled
    simulation are cached per function object.
    """

    theta: ParamVector
    inertia: Callable = eqx.field(static=True)
    potential: Callable | None = eqx.field(static=True)
    friction: Callable | None = eqx.field(static=True)
    dof: int = eqx.field(static=True)
    limits: tuple[tuple[float, float], ...] | None = eqx.field(static=True)

    def __init__(
        self,
        inertia: Callable,
        theta,
        potential: Callable | None = None,
        friction: Callable | None = None,
        *,
        n: int | None = None,
        joint_range=None,
        check: bool = True,
    ):
        if not callable(inertia):
            raise ValueError(f"inertia must be a function inertia(q, theta) -> (n, n), got {inertia!r}")
        for name, fn in (("potential", potential), ("friction", friction)):
            if fn is not None and not callable(fn):
                raise ValueError(f"{name} must be a function or None, got {fn!r}")
        self.theta = as_float_array(theta)
        self.inertia = inertia
        self.potential = potential
        self.friction = friction
        self.dof = _infer_dof(inertia, self.theta) if n is None else int(n)
        if joint_range is None:
            self.limits = None
        else:
            self.limits = tuple((float(lo), float(hi)) for lo, hi in np.asarray(joint_range, float).reshape(-1, 2))
        if check:
            construction_check(self)

    @property
    def n(self) -> int:
        return self.dof

    def joint_range(self) -> Float[Array, "n 2"]:
        if self.limits is None:
            return super().joint_range()
        return jnp.asarray(self.limits, dtype=self.theta.dtype)

    def mass_matrix(self, q, theta):
        return self.inertia(q, theta)

    def potential_energy(self, q, theta):
        if self.potential is None:
            return jnp.zeros((), q.dtype)
        return self.potential(q, theta)

    def friction_torque(self, dq, theta):
        if self.friction is None:
            return jnp.zeros_like(dq)
        return self.friction(dq, theta)
