"""Solvers that take the closed loop's stiff blocks out of the step-size choice: an exponential
Runge-Kutta method (``ETDRK4``) and an IMEX additive Runge-Kutta method (``IMEXKenCarp``).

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

``IMEXKenCarp`` takes the same ``L`` implicitly and can take a second kind of block: a leaf
marked ``JacobianBlock`` (the closed loop marks the arm's ``q, dq`` and ``tau_f``, solver
``"kencarp5_arm"``) has its whole rate in the implicit part, forcing included, solved by a
simplified Newton iteration with ``W = I - h gamma J`` from the block's own Jacobian at the step's
start (forward-mode autodiff, ``size(block)`` tangents). Taking only ``J dq`` implicitly and the
rest explicitly fails there: the velocity's forcing ``v_r (q_d' + alpha e)`` is as stiff as its
mode and time-varying, and an additive IMEX pair is then only first-order accurate in that
component (``tests/test_solver.py`` shows it on ``v' = -D (v - sin t) + cos t``); and with ``dq``
alone in the block, ``q`` (explicit) is such a forcing through ``v_r alpha e``, and ``tau_f``
follows ``v_r r``. One Newton step
(the default) is exact where the block's rate is affine in the block and leaves a fourth-order
method where it is not; ``newton_steps=2`` restores fifth order (both by fitted slope in the tests).
Both kinds of block filter the embedded error estimate through ``(I - h gamma L)^-1``
(Shampine's filter, as in Radau5), without which a stiff mode's raw estimate set some runs' step
counts to twice the batch median.
"""

from collections.abc import Callable
from typing import ClassVar

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from .. import _linalg as linalg
from .._types import Array, Float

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
    C = linalg.cholesky(0.5 * (G + G.T))
    lam, Q = linalg.eigh(C.T @ A @ C)  # every segment: unrolled sweeps (measured 9 % of a run faster than the loop form)
    V = C @ Q
    V_inv = Q.T @ linalg.lower_triangular_inverse(C)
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


def _is_operator_leaf(x) -> bool:
    """A leaf of a linear-part tree: ``None`` (explicit), a ``ModalOperator`` or a ``JacobianBlock``."""
    return x is None or isinstance(x, (ModalOperator, JacobianBlock))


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
        ops = self.linear_part(t0, y0, args)
        if any(isinstance(op, JacobianBlock) for op in jtu.tree_leaves(ops, is_leaf=_is_operator_leaf)):
            raise ValueError("ETDRK4 takes ModalOperator leaves only; a JacobianBlock needs IMEXKenCarp")
        return ops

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
            return jtu.tree_map(fn, ops, *trees, is_leaf=_is_operator_leaf)

        weights = leafwise(lambda op, _: _coefficients(jnp.zeros_like(h) if op is None else h * op.mu), y0)

        def apply(name, x):
            """The weight ``name`` (a function of ``h L``) applied to the pytree ``x``."""

            def one(op, w, xi):
                return w[name] * xi if op is None else op.apply(w[name], xi)

            return jtu.tree_map(one, ops, weights, x, is_leaf=_is_operator_leaf)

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


class JacobianBlock(eqx.Module):
    """Marks a leaf of the implicit block of an ``IMEXKenCarp`` step: all marked leaves form one
    coupled block whose whole rate is implicit, with ``J = d f_block / d y_block`` by forward-mode
    autodiff at each step's start (the step's first stage comes with it) held fixed through the
    step, like a W-method's ``W``. The closed loop marks the arm's ``q``, ``dq`` and the torque
    filter ``tau_f``: the feedback mode ``-M(q)^-1 (K_r + v_r + ...)`` is the stiffness left once
    the CL block is implicit."""


class IMEXKenCarp(diffrax.AbstractAdaptiveSolver):
    """Additive Runge-Kutta (Kennedy-Carpenter KenCarp 3/4/5 tableaus, from diffrax) with two
    kinds of implicit part, everything else explicit: the CL block ``L v`` as in ``ETDRK4`` (a
    ``ModalOperator`` leaf: diagonal solves in its modal form, no Newton iteration) and the whole
    rate of the ``JacobianBlock`` leaves (``newton_steps`` simplified-Newton steps per stage with
    ``W = I - h gamma J``, a small dense solve). No Jacobian of the full state; L-stable in both,
    the pair's own embedded estimate, filtered through ``(I - h gamma L)^-1`` at the implicit
    leaves. ``variant``: 3, 4 or 5 (the default). Without FSAL: ``s`` evaluations per step, plus
    ``newton_steps`` per implicit stage and a linearisation where a ``JacobianBlock`` is present."""

    linear_part: Callable | None = eqx.field(static=True, default=None)
    variant: int = eqx.field(static=True, default=5)
    newton_steps: int = eqx.field(static=True, default=1)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def __check_init__(self):
        if self.newton_steps < 1:
            raise ValueError(f"IMEXKenCarp.newton_steps must be at least 1, got {self.newton_steps}")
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
        explicit, implicit = self._tableaus()
        gamma = float(implicit.a_diagonal[1])
        assert all(float(g) == gamma for g in implicit.a_diagonal[1:])  # ESDIRK: one W per step
        h = t1 - t0
        ops, treedef = jtu.tree_flatten(solver_state, is_leaf=_is_operator_leaf)
        y_leaves = treedef.flatten_up_to(y0)
        block = [i for i, op in enumerate(ops) if isinstance(op, JacobianBlock)]
        sizes = [y_leaves[i].size for i in block]
        offsets = np.cumsum([0] + sizes)

        def rate_leaves(t, leaves):
            return treedef.flatten_up_to(terms.vf(t, treedef.unflatten(leaves), args))

        def pack(leaves):
            return jnp.concatenate([leaves[i].reshape(-1) for i in block])

        def unpack(z):
            return {i: z[o:o + m].reshape(y_leaves[i].shape) for i, o, m in zip(block, offsets, sizes)}

        def with_block(leaves, z):
            """``leaves`` with the block's leaves replaced by the packed values ``z``."""
            out = list(leaves)
            for i, v in unpack(z).items():
                out[i] = v
            return out

        # The marked leaves form one coupled block: J = d f_block / d y_block at (t0, y0).
        if block:
            def block_rate(z):
                f = rate_leaves(t0, with_block(y_leaves, z))
                return pack(f), f

            z0 = pack(y_leaves)
            _, tangent, f0 = jax.linearize(block_rate, z0, has_aux=True)
            J = jax.vmap(tangent, out_axes=1)(jnp.eye(z0.shape[0], dtype=z0.dtype))
            W_inv = linalg.inv(jnp.eye(z0.shape[0], dtype=z0.dtype) - (h * gamma) * J)
        else:
            f0 = rate_leaves(t0, y_leaves)
        # At a CL leaf the implicit rates are kept in L's modal coordinates (L Y = V (mu z)), so a
        # stage costs one V^-1 and one V product (measured: 0.5 us of a 2.1 us step in physical ones).
        modal = {i: (op, 1.0 / (1.0 - (h * gamma) * op.mu)) for i, op in enumerate(ops) if isinstance(op, ModalOperator)}
        implicit_leaves = sorted(set(modal) | set(block))

        def block_rates(f):
            """The implicit part's rate at the block's leaves: the full rate (the block is taken
            implicitly whole, forcing included)."""
            return {i: f[i] for i in block}

        def combine(coefficients, fs):
            pairs = [(float(c), f) for c, f in zip(coefficients, fs) if float(c) != 0.0]
            return [sum(c * f[j] for c, f in pairs) for j in range(len(y_leaves))]

        # An additive splitting f = f_E + f_I: f_I is L v at the CL leaf and the whole rate at the
        # block's leaves; f_E the rest. Stored per stage: the full rate f_j and f_I at the implicit
        # leaves. With the same b for both parts, y1 = y0 + h sum_j b_j f_j; a stage's right-hand
        # side is y0 + h sum_j aE_ij f_j, plus h sum_j (aI_ij - aE_ij) f_I,j at the implicit leaves.
        rates = [f0]
        i_rates = [block_rates(f0)]
        for j, (op, _) in modal.items():
            i_rates[0][j] = op.mu * op.to_modal(y_leaves[j])
        for i, c in enumerate(explicit.c):
            ti = t0 + float(c) * h
            explicit_part = combine(explicit.a_lower[i], rates)
            coefficients = [float(ai) - float(ae) for ai, ae in zip(implicit.a_lower[i], explicit.a_lower[i])]
            stage = [y + h * e for y, e in zip(y_leaves, explicit_part)]
            implicit_sums = {j: h * sum(cf * ly[j] for cf, ly in zip(coefficients, i_rates) if cf != 0.0)
                             for j in implicit_leaves}
            modal_rates = {}
            for j, (op, w) in modal.items():
                z = w * (op.to_modal(stage[j]) + implicit_sums[j])
                stage[j] = op.from_modal(z)
                modal_rates[j] = op.mu * z
            for j in block:
                stage[j] = stage[j] + implicit_sums[j]
            if block:
                # Y_B = rhs + h gamma f_B(t_i, Y): simplified Newton with the step-start W = I - h gamma J,
                # from the previous stage's rate as predictor (exact in one iteration where f_B is
                # affine in Y_B and J is exact).
                rhs = pack(stage)
                z = rhs + (h * gamma) * pack(rates[-1])
                for _ in range(self.newton_steps):
                    residual = z - rhs - (h * gamma) * pack(rate_leaves(ti, with_block(stage, z)))
                    z = z - W_inv @ residual
                stage = with_block(stage, z)
            rates.append(rate_leaves(ti, stage))
            i_rates.append({**block_rates(rates[-1]), **modal_rates})
        y1 = treedef.unflatten([y + h * d for y, d in zip(y_leaves, combine(explicit.b_sol, rates))])
        error = [h * d for d in combine(explicit.b_error, rates)]
        # The estimate filtered through (I - h gamma L)^-1 at the implicit leaves (Shampine's filter,
        # as in Radau5: Hairer and Wanner, IV.8): the raw estimate of a stiff mode is O(h |L|)
        # too large and set the step of some runs to twice the batch median.
        for j, (op, w) in modal.items():
            error[j] = op.from_modal(w * op.to_modal(error[j]))
        if block:
            error = with_block(error, W_inv @ pack(error))
        y_error = treedef.unflatten(error)
        return y1, y_error, dict(y0=y0, y1=y1), solver_state, diffrax.RESULTS.successful
