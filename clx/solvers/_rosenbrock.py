"""A Rosenbrock method with the whole closed loop's Jacobian: ``Rodas5``.

The structured solvers (``IMEXKenCarp``, ``ETDRK4``) take only blocks the law or the arm names
implicitly; the rest of the loop stays explicit and sets their step (the arm's feedback mode, the
gradient term's coupling ``Gamma Y_d^T r`` at large ``Gamma``, the damping ``v_r`` at large
``k_n``). A Rosenbrock method linearises the whole vector field once per step,
``J = df/dy (t0, y0)`` and ``f_t = df/dt (t0, y0)`` by forward-mode autodiff (one
``jax.linearize`` and at most ``size(y) + 1`` tangents), and solves each stage with the same
``W = I - h gamma J``. It is L-stable in every mode, needs no structure from the controller (a
user's own law runs on it as it is), and has no Newton iteration.

Stages, in Hairer and Wanner's transformed form (Solving ODEs II, IV.7, (7.25)): for
``i = 1..s``,

    (I / (h gamma) - J) k_i = f(t0 + c_i h, y0 + sum_j a_ij k_j) + sum_j (C_ij / h) k_j + h d_i f_t,

``y1 = y0 + sum_{j <= 5} a_6j k_j + k_6 + k_7 + k_8`` (stiffly accurate: the last stages are
evaluated at the solution itself) and the embedded fourth-order estimate is ``k_8``. Tableaus:
Di Marzo's Rodas5 (1993; ``variant="rodas5"``) and Steinebach's Rodas5P (2023, tuned for
moderate tolerances, ``variant="rodas5p"``), eight stages, order 5(4), both stiffly accurate.
The coefficients below are the published ones.

The Jacobian's structure is read once per trace (``clx.jacobian_pattern``, from the jaxpr of the
vector field's jvp, without sampling) and used twice (``_block_solve``): columns that share
no row are taken in one tangent, and ``W`` is solved block by block in block lower-triangular
order. For FSFB's 21 states that is 10 tangents instead of 21 and one 9 x 9 inverse (``q``,
``q'``, ``theta_hat``) with 12 divisions (the filters, which feed nothing back) instead of a
21 x 21 inverse. ``structured=False`` takes the whole dense matrix (the same numbers to
round-off; for comparison).

Cost of a step: eight evaluations of ``f``, the linearisation with one tangent per colour plus
``f_t``, the blocks' inverses (``_linalg.inv_unpivoted``, no LAPACK) and eight block solves.
Measured (FSFB, ``vmap`` of 1024 runs, one core, the step alone in a loop): 3.4-3.7 us on the
pattern against 12-14 us on the dense matrix; in a whole run with the adaptive loop, ~6 us a step
against KenCarp5's ~2.2 us (benchmarks/notes.md, eighth round).
"""

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from . import _block_solve as block_solve
from ._jacobian_pattern import jacobian_pattern

# gamma, c_2..c_5, d_1..d_5, a (rows 2..6), C (rows 2..8)
_TABLEAUS = {
    "rodas5": dict(
        gamma=0.19,
        c=(0.38, 0.3878509998321533, 0.4839718937873840, 0.4570477008819580),
        d=(0.19, -0.1823079225333714636, -0.319231832186874912, 0.3449828624725343, -0.377417564392089818),
        a=((2.0,),
           (3.040894194418781, 1.041747909077569),
           (2.576417536461461, 1.622083060776640, -0.9089668560264532),
           (2.760842080225597, 1.446624659844071, -0.3036980084553738, 0.2877498600325443),
           (-14.09640773051259, 6.925207756232704, -41.47510893210728, 2.343771018586405, 24.13215229196062)),
        C=((-10.31323885133993,),
           (-21.04823117650003, -7.234992135176716),
           (32.22751541853323, -4.943732386540191, 19.44922031041879),
           (-20.69865579590063, -8.816374604402768, 1.260436877740897, -0.7495647613787146),
           (-46.22004352711257, -17.49534862857472, -289.6389582892057, 93.60855400400906, 318.3822534212147),
           (34.20013733472935, -14.15535402717690, 57.82335640988400, 25.83362985412365, 1.408950972071624,
            -6.551835421242162),
           (42.57076742291101, -13.80770672017997, 93.98938432427124, 18.77919633714503, -31.58359187223370,
            -6.685968952921985, -5.810979938412932)),
    ),
    "rodas5p": dict(
        gamma=0.21193756319429014,
        c=(0.6358126895828704, 0.4095798393397535, 0.9769306725060716, 0.4288403609558664),
        d=(0.21193756319429014, -0.42387512638858027, -0.3384627126235924, 1.8046452872882734, 2.325825639765069),
        a=((3.0,),
           (2.849394379747939, 0.45842242204463923),
           (-6.954028509809101, 2.489845061869568, -10.358996098473584),
           (2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641),
           (-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946)),
        C=((-14.155112264123755,),
           (-17.97296035885952, -2.859693295451294),
           (147.12150275711716, -1.41221402718213, 71.68940251302358),
           (165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306),
           (24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125, -0.6610691825249471),
           (30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783, -19.097331116725623,
            -28.087943162872662),
           (37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047, -40.06618937091002,
            -54.66780262877968, -9.48861652309627)),
    ),
}

VARIANTS = tuple(_TABLEAUS)


class Rodas5(diffrax.AbstractAdaptiveSolver):
    """Rosenbrock 5(4), stiffly accurate, with the whole loop's Jacobian by forward-mode autodiff at
    each step's start (``clx.SOLVERS`` name ``"rodas5"``; ``variant="rodas5p"`` for Steinebach's
    coefficients). For any vector field; needs no ``cl_gain``. ``jit``, ``vmap`` and ``grad``
    compose (the gradient goes through ``J`` too: a second derivative of the vector field).
    ``structured`` (default): take the Jacobian and solve ``W`` along the vector field's structural
    pattern; ``False``: the whole dense matrix, one tangent per state."""

    variant: str = eqx.field(static=True, default="rodas5")
    structured: bool = eqx.field(static=True, default=True)

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.LocalLinearInterpolation

    def __check_init__(self):
        if self.variant not in _TABLEAUS:
            raise ValueError(f"Rodas5.variant must be one of {VARIANTS}, got {self.variant!r}")

    def order(self, terms):
        return 5

    def error_order(self, terms):
        return 5  # the local order of the estimate k_8, as diffrax counts it (Tsit5's 5(4): 5)

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        tab = _TABLEAUS[self.variant]
        gamma = tab["gamma"]
        h = t1 - t0
        z0, unravel = ravel_pytree(y0)
        m = z0.shape[0]

        def rate(t, z):
            return ravel_pytree(terms.vf(t, unravel(z), args))[0]

        if self.structured:
            pattern = jacobian_pattern(lambda z: rate(t0, z), z0)
        else:
            pattern = np.ones((m, m), bool)
        plan = block_solve.plan_from_pattern(pattern)
        order, back = plan.order, plan.inverse_order

        # The stages run in the plan's order, in which W is block lower-triangular (``take``: slices
        # of the permutation's contiguous runs, a gather if it has many).
        def f(t, zp):
            return block_solve.take(rate(t, block_solve.take(zp, back)), order)

        z0 = block_solve.take(z0, order)
        hg = h * gamma
        f0, tangent = jax.linearize(f, t0, z0)
        # One batch of tangents: the Jacobian's columns (summed by colour), then f_t.
        seeds = plan.seeds(z0.dtype)
        k = seeds.shape[0]
        dts = jnp.concatenate([jnp.zeros(k, z0.dtype), jnp.ones(1, z0.dtype)]).astype(jnp.result_type(t0))
        dzs = jnp.concatenate([seeds, jnp.zeros((1, m), z0.dtype)])
        columns = jax.vmap(tangent)(dts, dzs)
        f_t = columns[k]
        factors = block_solve.factor(plan, plan.jacobian(columns[:k]), hg)

        def solve(rhs):
            """``(I / (h gamma) - J)^-1 rhs``."""
            return hg * factors.solve(rhs)

        c, d, a, C = (0.0, *tab["c"], 1.0, 1.0, 1.0), tab["d"], tab["a"], tab["C"]
        # h = 0 in a finished run's lanes of a vmapped loop: 0 there, not inf * 0 (NaN in reverse mode)
        inv_h = jnp.where(h == 0, 0.0, 1.0 / jnp.where(h == 0, 1.0, h))

        def combine(coefficients, vectors, scale=1.0):
            return sum((coefficient * scale) * v for coefficient, v in zip(coefficients, vectors))

        ks = [solve(f0 + (h * d[0]) * f_t)]
        z = z0
        for i in range(1, 8):
            # stages 7 and 8 are evaluated where the previous one ended (stiffly accurate)
            z = z0 + combine(a[i - 1], ks) if i <= 5 else z + ks[-1]
            rhs = f(t0 + c[i] * h, z) + combine(C[i - 1], ks, inv_h)
            if i < len(d):
                rhs = rhs + (h * d[i]) * f_t
            ks.append(solve(rhs))
        z1 = z + ks[-1]
        y1 = unravel(block_solve.take(z1, back))
        # A zero pivot (the elimination does not pivot) makes the step non-finite, which the
        # step-size controller rejects; at a smaller h, W is nearer I.
        y_error = unravel(block_solve.take(ks[-1], back))
        return y1, y_error, dict(y0=y0, y1=y1), None, diffrax.RESULTS.successful
