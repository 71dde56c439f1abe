"""An exponential Runge-Kutta solver that takes the concurrent-learning term's stiffness out of
the step-size choice.

Between two recording instants the CL term is affine in the estimate with a constant matrix:
the rate of one leaf ``v`` of the controller's state (``theta_hat``, or ``psi`` for the
output-feedback laws) contains ``-k_theta G A v`` with ``A = sum_i Y_i^T Y_i`` and the law's
adaptation gain ``G`` (``Gamma``, or the composite law's ``P``, frozen at the segment start).
Its eigenvalues reach ``-k_theta lambda_max(G A)`` (about -718 1/s at the default gains), which
sets an explicit method's step. ``ETDRK4`` splits the vector field as ``f(t, y) = L y + N(t, y)``
with that block as ``L`` and integrates ``L`` exactly (Cox and Matthews' ETDRK4, whose
quadrature weights are the ``phi`` functions of ``h L``); ``N`` is everything else, explicit.

Any ``L`` gives a consistent fourth-order method (the splitting is exact); the choice only
decides which modes are free of the explicit stability limit. ``L`` is diagonalised once per
segment (``G = C C^T``, ``C^T A C = Q diag(lam) Q^T``, so ``L = -k_theta (C Q) diag(lam) (C Q)^-1``)
and held fixed under ``jax.lax.stop_gradient`` (derivatives are those of the same scheme with
``L`` a constant: exact for the ODE up to the integration error, and free of ``eigh``'s
degenerate-eigenvalue derivative at ``A = 0``).

Error estimate: the same weights with ``N(t1, y1)`` (the next step's first stage, FSAL) in place
of the last stage ``N(t1, c)``, a third-order result, so the pair is 4(3) with four new
evaluations per step (Tsit5: six). With ``L = 0`` (no structure exposed, or ``k_theta = 0``)
the method is the classical RK4 with that embedded estimate.
"""

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu

from ._types import Array, Float

_SERIES_TERMS = 18  # phi_k(z) by its Taylor series for |z| < 1: remainder below 1e-17


class ModalOperator(eqx.Module):
    """A diagonalisable ``p x p`` operator ``L = V diag(mu) V^-1``, held as ``V``, ``mu``, ``V^-1``."""

    V: Float[Array, "p p"]
    mu: Float[Array, " p"]
    V_inv: Float[Array, "p p"]

    def to_modal(self, x: Float[Array, " p"]) -> Float[Array, " p"]:
        """``V^-1 x`` (a broadcast product-and-sum form measured 1.3x slower under vmap)."""
        return self.V_inv @ x

    def from_modal(self, z: Float[Array, " p"]) -> Float[Array, " p"]:
        return self.V @ z

    def apply(self, weights: Float[Array, " p"], x: Float[Array, " p"]) -> Float[Array, " p"]:
        """``V diag(weights) V^-1 x``."""
        return self.from_modal(weights * self.to_modal(x))


def cl_operator(k_theta, G: Float[Array, "p p"], A: Float[Array, "p p"]) -> ModalOperator:
    """``L = -k_theta G A`` in modal form, for symmetric positive-definite ``G`` and symmetric
    positive-semidefinite ``A`` (``G A`` is similar to ``C^T A C``, so its spectrum is real)."""
    G, A, k_theta = jax.lax.stop_gradient((G, A, k_theta))
    C = jnp.linalg.cholesky(0.5 * (G + G.T))
    S = C.T @ A @ C
    lam, Q = jnp.linalg.eigh(0.5 * (S + S.T))
    V = C @ Q
    V_inv = jax.scipy.linalg.solve_triangular(C, jnp.eye(C.shape[0], dtype=C.dtype), lower=True)
    V_inv = Q.T @ V_inv
    return ModalOperator(V=V, mu=-k_theta * lam, V_inv=V_inv)


def phi_functions(z: Array) -> tuple[Array, Array, Array, Array]:
    """``(exp(z), phi_1(z), phi_2(z), phi_3(z))``, ``phi_k(z) = sum_j z^j / (j + k)!``, elementwise."""
    small = jnp.abs(z) < 1.0
    zs = jnp.where(small, z, 0.0)
    zl = jnp.where(small, 1.0, z)  # the closed forms never see z near 0 (safe for gradients too)
    series = []
    for k in (1, 2, 3):
        coefficient, total, power = 1.0, jnp.zeros_like(z), jnp.ones_like(z)
        for j in range(_SERIES_TERMS):
            coefficient = 1.0 / float(_factorial(j + k))
            total = total + coefficient * power
            power = power * zs
        series.append(total)
    e = jnp.exp(z)
    p1 = (jnp.exp(zl) - 1.0) / zl
    p2 = (p1 - 1.0) / zl
    p3 = (p2 - 0.5) / zl
    return (
        e,
        jnp.where(small, series[0], p1),
        jnp.where(small, series[1], p2),
        jnp.where(small, series[2], p3),
    )


def _factorial(m: int) -> int:
    out = 1
    for i in range(2, m + 1):
        out *= i
    return out


def _is_op_leaf(x) -> bool:
    return x is None or isinstance(x, ModalOperator)


def _coefficients(z):
    e2, p1h, _, _ = phi_functions(z / 2)
    e, p1, p2, p3 = phi_functions(z)
    return dict(
        half_exp=e2, half_phi1=p1h, exp=e, f1=p1 - 3.0 * p2 + 4.0 * p3, f2=p2 - 2.0 * p3, f3=4.0 * p3 - p2
    )


class ETDRK4(diffrax.AbstractAdaptiveSolver):
    """Exponential RK4 (Cox-Matthews) with an embedded third-order estimate, for
    ``y' = L y + N(t, y)`` where ``linear_part(t0, y0, args)`` gives ``L`` at a solve's start as a
    pytree like ``y`` (a ``ModalOperator`` at a stiff leaf, ``None`` at the others).

    ``linear_part=None``: ``L = 0`` (classical RK4 4(3)). ``clx.simulate`` binds the closed
    loop's CL operator; pass ``clx.ETDRK4()`` there.
    """

    linear_part: Callable | None = eqx.field(static=True, default=None)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def order(self, terms):
        return 4

    def error_order(self, terms):
        return 4

    def _operators(self, t0, y0, args):
        if self.linear_part is None:
            return jtu.tree_map(lambda _: None, y0)
        return self.linear_part(t0, y0, args)

    def init(self, terms, t0, t1, y0, args):
        return self._operators(t0, y0, args), jnp.array(True), jtu.tree_map(jnp.zeros_like, y0)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        ops, first_step, f_stored = solver_state
        h = t1 - t0

        def vf(t, y):
            return terms.vf(t, y, args)

        def leafwise(fn, *trees):
            return jtu.tree_map(fn, ops, *trees, is_leaf=_is_op_leaf)

        weights = leafwise(lambda op, _: _coefficients(jnp.zeros_like(h) if op is None else h * op.mu), y0)

        def apply(name, x):
            """The weight ``name`` (a function of ``h L``) applied to the pytree ``x``."""

            def one(op, w, xi):
                return w[name] * xi if op is None else op.apply(w[name], xi)

            return jtu.tree_map(one, ops, weights, x, is_leaf=_is_op_leaf)

        def nonlinear(f, y):
            return leafwise(lambda op, fi, yi: fi if op is None else fi - op.apply(op.mu, yi), f, y)

        def add(*terms_):
            return jtu.tree_map(lambda *xs: sum(xs), *terms_)

        def scale(c, x):
            return jtu.tree_map(lambda a: c * a, x)

        fresh = first_step | made_jump
        f0 = jax.lax.cond(
            eqxi.unvmap_any(fresh),
            lambda: jtu.tree_map(lambda a, b: jnp.where(fresh, a, b), vf(t0, y0), f_stored),
            lambda: f_stored,
        )
        n0 = nonlinear(f0, y0)
        half = 0.5 * h
        e_half_y0 = apply("half_exp", y0)
        a = add(e_half_y0, scale(half, apply("half_phi1", n0)))
        na = nonlinear(vf(t0 + half, a), a)
        b = add(e_half_y0, scale(half, apply("half_phi1", na)))
        nb = nonlinear(vf(t0 + half, b), b)
        c = add(apply("half_exp", a), scale(half, apply("half_phi1", add(scale(2.0, nb), scale(-1.0, n0)))))
        nc = nonlinear(vf(t1, c), c)
        y1 = add(
            apply("exp", y0),
            scale(h, add(apply("f1", n0), apply("f2", scale(2.0, add(na, nb))), apply("f3", nc))),
        )
        f1 = vf(t1, y1)
        y_error = scale(h, apply("f3", add(nonlinear(f1, y1), scale(-1.0, nc))))
        dense_info = dict(y0=y0, y1=y1)
        return y1, y_error, dense_info, (ops, jnp.array(False), f1), diffrax.RESULTS.successful


class IMEXKenCarp(diffrax.AbstractAdaptiveSolver):
    """Additive Runge-Kutta (Kennedy-Carpenter KenCarp 3/4/5 tableaus, from diffrax) with the
    same ``L`` as ``ETDRK4`` taken implicitly and everything else explicitly. Each implicit stage
    is the linear solve ``(I - h gamma L) Y = rhs``, diagonal in ``L``'s modal form (no Newton
    iteration, no Jacobian of the full state); L-stable in ``L``, the pair's own embedded
    estimate. ``variant``: 3, 4 or 5 (the default). Without FSAL: ``s`` evaluations per step."""

    linear_part: Callable | None = eqx.field(static=True, default=None)
    variant: int = eqx.field(static=True, default=5)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def __check_init__(self):
        if self.variant not in (3, 4, 5):
            raise ValueError(f"IMEXKenCarp.variant must be 3, 4 or 5, got {self.variant}")

    def _tableaus(self):
        cls = {3: diffrax.KenCarp3, 4: diffrax.KenCarp4, 5: diffrax.KenCarp5}[self.variant]
        return cls.tableau.tableaus

    def order(self, terms):
        return self.variant

    def error_order(self, terms):
        return self.variant

    def init(self, terms, t0, t1, y0, args):
        if self.linear_part is None:
            return jtu.tree_map(lambda _: None, y0)
        return self.linear_part(t0, y0, args)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        ops = solver_state
        explicit, implicit = self._tableaus()
        h = t1 - t0

        def leafwise(fn, *trees):
            return jtu.tree_map(fn, ops, *trees, is_leaf=_is_op_leaf)

        def combine(coefficients, fs):
            pairs = [(float(c), f) for c, f in zip(coefficients, fs) if float(c) != 0.0]
            return jtu.tree_map(lambda *xs: sum(c * x for (c, _), x in zip(pairs, xs)), *[f for _, f in pairs])

        # Stored per stage: the full rate f_j and, at the operator leaves only, L Y_j. With the
        # same b for both parts, y1 = y0 + h sum_j b_j f_j; a stage's right-hand side is
        # y0 + h sum_j aE_ij f_j, plus h sum_j (aI_ij - aE_ij) L Y_j at the operator leaves.
        def stage_rhs(i):
            explicit_part = combine(explicit.a_lower[i], rates)
            coefficients = [float(ai) - float(ae) for ai, ae in zip(implicit.a_lower[i], explicit.a_lower[i])]

            def one(op, y, e, *lys):
                if op is None:
                    return y + h * e
                return y + h * (e + sum(c * ly for c, ly in zip(coefficients, lys) if c != 0.0))

            return leafwise(one, y0, explicit_part, *linear_rates)

        def solve(gamma, x):
            """``Y = (I - h gamma L)^-1 x`` and ``L Y`` at the operator leaves (``None`` elsewhere)."""

            def one(op, xi):
                if op is None:
                    return xi, None
                z = op.to_modal(xi)
                w = 1.0 / (1.0 - h * gamma * op.mu)
                return op.from_modal(w * z), op.from_modal(op.mu * w * z)

            pairs = leafwise(one, x)
            is_pair = lambda v: isinstance(v, tuple)
            return (jtu.tree_map(lambda v: v[0], pairs, is_leaf=is_pair),
                    jtu.tree_map(lambda v: v[1], pairs, is_leaf=is_pair))

        rates = [terms.vf(t0, y0, args)]
        linear_rates = [leafwise(lambda op, yi: None if op is None else op.apply(op.mu, yi), y0)]
        for i, c in enumerate(explicit.c):
            y_stage, ly = solve(float(implicit.a_diagonal[i + 1]), stage_rhs(i))
            rates.append(terms.vf(t0 + float(c) * h, y_stage, args))
            linear_rates.append(ly)
        y1 = jtu.tree_map(lambda y, d: y + h * d, y0, combine(explicit.b_sol, rates))
        y_error = jtu.tree_map(lambda d: h * d, combine(explicit.b_error, rates))
        return y1, y_error, dict(y0=y0, y1=y1), ops, diffrax.RESULTS.successful
