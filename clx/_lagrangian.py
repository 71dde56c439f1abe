"""Euler-Lagrange systems from the functions that define their physics, linear in ``theta``.

``AbstractLagrangianSystem`` derives the dynamics from three functions of ``(state, theta)``;
``LagrangianSystem`` takes them as callables (a user's arm), the built-in arms of ``_arms.py``
define them as methods. A user gives the inertia matrix ``M(q; theta)`` and, optionally, the potential energy
``P(q; theta)`` and the friction torque ``F(dq; theta)``. Everything else is derived by autodiff:

- ``G(q) = dP/dq``;
- ``C(q, dq)`` in Christoffel form, ``C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i``,
  computed from one forward-mode Jacobian ``dM/dq`` as ``C = 1/2 (M' + J - J^T)`` with
  ``M' = sum_i dM/dq_i dq_i`` and ``J = d(M(q) dq)/dq``;
- the Slotine-Li regressor ``Y(q, dq, v, a)``: the Jacobian with respect to ``theta`` of
  ``M a + C(q, dq) v + G + F(v)``, exact because the dynamics are linear in ``theta``.

``check`` verifies what the adaptive laws rely on (linearity in ``theta``, ``M`` symmetric positive
definite, ``xi^T (M' - 2C) xi = 0``) at sampled states; the constructor runs it when ``theta`` is
concrete and refuses a system that fails, naming the property and the state.
"""

from collections import OrderedDict
from collections.abc import Callable
import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _linalg as linalg
from ._misc import as_float_array, is_concrete
from ._system import AbstractSystem
from ._types import Array, Float, InertiaMatrix, JointVector, ParamVector, Scalar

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


def construction_check(system: AbstractLagrangianSystem) -> None:
    """What a constructor with ``check=True`` runs: the invariants first (clear shape errors), then
    ``check`` (remembered per plant), skipped for traced or batched ``theta``."""
    system._check_invariants()
    if system.theta.ndim == 1 and is_concrete(system.theta):
        _checked(system)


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


# ------------------------------------------------------------------------------------------------
# The check
# ------------------------------------------------------------------------------------------------


def _samples(system: AbstractSystem, num: int, seed: int):
    rng = np.random.default_rng(seed)
    n, p = system.n, system.p
    lo, hi = np.asarray(system.joint_range(), float).T
    lo, hi = np.maximum(lo, -1e3), np.minimum(hi, 1e3)
    theta = np.asarray(system.theta, float)
    scale = np.where(theta != 0, np.abs(theta), 1.0)
    return dict(
        q=lo + (hi - lo) * rng.random((num, n)),
        dq=2.0 * rng.standard_normal((num, n)),
        xi=rng.standard_normal((num, n)),
        # two parameter vectors per sample and the coefficients of their combination
        th1=theta + scale * rng.uniform(-0.5, 0.5, (num, p)),
        th2=scale * rng.standard_normal((num, p)),
        ab=np.stack([rng.uniform(0.5, 2.0, num), rng.uniform(-2.0, -0.5, num)], -1),
    )


def _residuals(system, s):
    """Per-sample relative residuals of each property (vmapped over the samples)."""
    lagrangian = isinstance(system, AbstractLagrangianSystem)

    def rel(x, ref):
        return jnp.max(jnp.abs(x)) / (1.0 + jnp.max(jnp.abs(ref)))

    def one(q, dq, xi, th1, th2, ab):
        a, b = ab[0], ab[1]
        out = {}
        if lagrangian:
            for name, f in (
                ("inertia", lambda th: system.mass_matrix(q, th)),
                ("potential", lambda th: system._G(q, th)),
                ("friction", lambda th: system.friction_torque(dq, th)),
            ):
                lhs = f(a * th1 + b * th2)
                rhs = a * f(th1) + b * f(th2)
                out["linear_" + name] = rel(lhs - rhs, jnp.abs(a * f(th1)) + jnp.abs(b * f(th2)))
        else:
            Y = system.regressor(q, dq, xi)
            out["linear_regressor"] = rel(Y @ system.theta - system.dynamics(q, dq, xi), system.dynamics(q, dq, xi))
        M = system.M(q)
        out["symmetric"] = rel(M - M.T, M)
        Ms = 0.5 * (M + M.T)
        eig = linalg.eigvalsh(Ms)
        out["eig_min"] = eig[0]
        out["eig_max"] = eig[-1]
        Mdot = jax.jvp(system.M, (q,), (dq,))[1]
        C = system.C(q, dq)
        out["skew"] = jnp.abs(xi @ (Mdot - 2.0 * C) @ xi) / (1.0 + jnp.max(jnp.abs(Mdot)) * (xi @ xi) + jnp.max(jnp.abs(C)) * (xi @ xi))
        out["mdot"] = rel(Mdot - C - C.T, jnp.abs(Mdot) + jnp.abs(C))
        # Euler-Lagrange: the Coriolis/centripetal torque is M' dq - 1/2 d(dq^T M dq)/dq
        el = Mdot @ dq - 0.5 * jax.grad(lambda s: dq @ system.M(s) @ dq)(q)
        out["coriolis"] = rel(C @ dq - el, jnp.abs(Mdot @ dq) + jnp.abs(el))
        return out

    return jax.vmap(one)(s["q"], s["dq"], s["xi"], s["th1"], s["th2"], s["ab"])


_residuals_jit = eqx.filter_jit(_residuals)


def _fmt(x) -> str:
    return np.array2string(np.asarray(x), precision=4, separator=", ", max_line_width=10_000).replace("\n", "")


def check(system: AbstractSystem, num: int = 32, seed: int = 0) -> AbstractSystem:
    """Verify the properties the adaptive laws rely on, at ``num`` sampled states.

    - linearity in ``theta``: ``f(a th1 + b th2) = a f(th1) + b f(th2)`` for ``M``, ``G`` and
      ``F`` (a ``LagrangianSystem``), or ``Y theta = dynamics`` (any other system), at random
      ``th1, th2`` and coefficients ``a > 0 > b`` (so an affine offset fails too);
    - ``M(q)`` symmetric and positive definite (for the system's ``theta``);
    - the skew-symmetry property ``xi^T (M' - 2 C) xi = 0``, ``M'`` by a jvp of ``M`` along ``dq``,
      ``M' = C + C^T``, and ``C(q, dq) dq = M' dq - 1/2 d(dq^T M dq)/dq``, the Coriolis torque of
      the Euler-Lagrange equations (a transposed ``C`` passes the first two, not this one).

    States: ``q`` uniform over ``system.joint_range()``, ``dq`` and ``xi`` Gaussian.
    Returns ``system``; raises ``ValueError`` naming the property, the state and ``theta``.
    """
    if system.theta.ndim != 1:
        raise ValueError(f"check needs a single system (theta of shape (p,)), got theta of shape {system.theta.shape}")
    if not is_concrete(system.theta):
        raise ValueError("check needs concrete parameter values (it cannot run on traced theta)")
    s = _samples(system, int(num), int(seed))
    dtype = system.theta.dtype
    with jax.ensure_compile_time_eval():
        out = _residuals_jit(system, {k: jnp.asarray(v, dtype) for k, v in s.items()})
    if any(not is_concrete(v) for v in jax.tree_util.tree_leaves(out)):
        return system  # called while tracing: nothing can be checked
    out = {k: np.asarray(v) for k, v in out.items()}
    tol = 10.0 * float(np.sqrt(np.finfo(np.dtype(dtype)).eps))  # 1.5e-7 in float64, 3.5e-3 in float32
    name = type(system).__name__
    theta = _fmt(system.theta)
    lagrangian_system = isinstance(system, AbstractLagrangianSystem)

    def first_bad(values):
        bad = np.flatnonzero(~(values <= tol))
        return int(bad[0]) if bad.size else None

    if lagrangian_system:
        labels = (
            ("inertia", "inertia M(q; theta)", "q"),
            ("potential", "gravity G(q; theta) = dP/dq", "q"),
            ("friction", "friction F(dq; theta)", "dq"),
        )
        for key, what, var in labels:
            i = first_bad(out["linear_" + key])
            if i is not None:
                raise ValueError(
                    f"{name} refused: property 'linear in theta' fails for the {what} at {var} = {_fmt(s[var][i])}: "
                    f"f(a th1 + b th2) != a f(th1) + b f(th2) with a = {s['ab'][i, 0]:.4g}, b = {s['ab'][i, 1]:.4g}, "
                    f"th1 = {_fmt(s['th1'][i])}, th2 = {_fmt(s['th2'][i])} (relative residual {out['linear_' + key][i]:.3g}). "
                    "The regressor Y(q, dq, ddq) theta = tau needs every term linear in theta."
                )
    else:
        i = first_bad(out["linear_regressor"])
        if i is not None:
            raise ValueError(
                f"{name} refused: property 'linear in theta' fails: Y(q, dq, ddq) theta != M ddq + C dq + G + F "
                f"at q = {_fmt(s['q'][i])}, dq = {_fmt(s['dq'][i])}, ddq = {_fmt(s['xi'][i])}, theta = {theta} "
                f"(relative residual {out['linear_regressor'][i]:.3g})"
            )
    i = first_bad(out["symmetric"])
    if i is not None:
        M = np.asarray(system.M(jnp.asarray(s["q"][i], dtype)))
        raise ValueError(
            f"{name} refused: property 'M symmetric' fails at q = {_fmt(s['q'][i])}, theta = {theta}: "
            f"max |M - M^T| = {np.max(np.abs(M - M.T)):.3g}, M = {_fmt(M)}"
        )
    eig_min, eig_max = out["eig_min"], out["eig_max"]
    bad = np.flatnonzero(~(eig_min > tol * np.maximum(np.abs(eig_max), 1e-300)))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{name} refused: property 'M positive definite' fails at q = {_fmt(s['q'][i])}, theta = {theta}: "
            f"smallest eigenvalue of M is {eig_min[i]:.4g} (largest {eig_max[i]:.4g})"
        )
    i = first_bad(out["skew"])
    if i is not None:
        raise ValueError(
            f"{name} refused: property 'skew symmetry xi^T (M' - 2C) xi = 0' fails at q = {_fmt(s['q'][i])}, "
            f"dq = {_fmt(s['dq'][i])}, xi = {_fmt(s['xi'][i])}, theta = {theta} "
            f"(relative residual {out['skew'][i]:.3g})"
        )
    i = first_bad(out["mdot"])
    if i is not None:
        raise ValueError(
            f"{name} refused: property 'M' = C + C^T' fails at q = {_fmt(s['q'][i])}, dq = {_fmt(s['dq'][i])}, "
            f"theta = {theta} (relative residual {out['mdot'][i]:.3g}; C is not in Christoffel form)"
        )
    i = first_bad(out["coriolis"])
    if i is not None:
        raise ValueError(
            f"{name} refused: property 'C(q, dq) dq = M' dq - 1/2 d(dq^T M dq)/dq' (Euler-Lagrange) fails at "
            f"q = {_fmt(s['q'][i])}, dq = {_fmt(s['dq'][i])}, theta = {theta} (relative residual {out['coriolis'][i]:.3g})"
        )
    return system


# Construction happens often (configs, factories, tree_at-free rebuilds): remember the systems
# that passed, keyed by their functions and parameter values.
_PASSED: "OrderedDict[tuple, bool]" = OrderedDict()
_PASSED_MAX = 256


def _checked(system: AbstractLagrangianSystem) -> None:
    theta = np.asarray(system.theta)
    # the tree structure holds the type and the static fields (a user's functions, n, joint range)
    key = (jax.tree_util.tree_structure(system), theta.dtype.str, theta.tobytes())
    if key in _PASSED:
        _PASSED.move_to_end(key)
        return
    check(system)
    _PASSED[key] = True
    if len(_PASSED) > _PASSED_MAX:
        _PASSED.popitem(last=False)
