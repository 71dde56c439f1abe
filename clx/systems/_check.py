"""The property check of any system: what the adaptive laws rely on, verified at sampled states.

``check`` tests linearity in ``theta``, ``M`` symmetric positive definite and
``xi^T (M' - 2C) xi = 0`` (with ``M' = C + C^T`` and the Euler-Lagrange Coriolis torque), and
refuses a system that fails, naming the property and the state. ``construction_check`` is what a
Lagrangian system's constructor runs when ``theta`` is concrete; it remembers the plants that passed.
"""

from collections import OrderedDict

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import _linalg as linalg
from ._lagrangian import AbstractLagrangianSystem
from .._misc import is_concrete
from ._system import AbstractSystem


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


def construction_check(system: AbstractLagrangianSystem) -> None:
    """What a constructor with ``check=True`` runs: the invariants first (clear shape errors), then
    ``check`` (remembered per plant), skipped for traced or batched ``theta``."""
    system._check_invariants()
    if system.theta.ndim == 1 and is_concrete(system.theta):
        _checked(system)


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
