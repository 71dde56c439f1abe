"""Explicit Runge-Kutta steps with the stages unrolled at trace time.

diffrax runs the stages of an explicit Runge-Kutta method in an inner loop over a stage buffer
(one ``dynamic_update_slice`` and one contraction against the whole buffer per stage), which
suits large states. The closed loop's state is small (tens of numbers) and is vmapped over
thousands of runs, where that inner loop and its buffer copies cost more than the vector field.
``unrolled(solver)`` returns the same method (same tableau, error estimate, FSAL and dense
interpolation) with the stages written out, so XLA fuses each stage's arithmetic.
"""

import dataclasses

import diffrax
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
from diffrax._solver.runge_kutta import ButcherTableau

_CLASSES: dict[type, type] = {}


def _combine(coefficients, fs):
    """``sum_j c_j f_j`` over pytrees, skipping zero coefficients (``None`` if all are zero)."""
    terms = [(float(c), f) for c, f in zip(coefficients, fs) if float(c) != 0.0]
    if not terms:
        return None
    return jtu.tree_map(lambda *leaves: sum(c * x for (c, _), x in zip(terms, leaves)), *[f for _, f in terms])


def _add(y0, increment):
    return y0 if increment is None else jtu.tree_map(lambda a, b: a + b, y0, increment)


def _init(self, terms, t0, t1, y0, args):
    if self.tableau.fsal:
        return jnp.array(True), jtu.tree_map(jnp.zeros_like, y0)
    return None


def _step(self, terms, t0, t1, y0, args, solver_state, made_jump):
    tab = self.tableau
    control = terms.contr(t0, t1)
    dt = t1 - t0

    def vf(t, y):
        return terms.vf(t, y, args)

    def prod(f):
        return None if f is None else terms.prod(f, control)

    if tab.fsal:
        first_step, f_stored = solver_state
        fresh = first_step | made_jump
        # Evaluated only when some run of a vmapped batch starts (a segment's first step).
        f0 = jax.lax.cond(
            eqxi.unvmap_any(fresh),
            lambda: jtu.tree_map(lambda a, b: jnp.where(fresh, a, b), vf(t0, y0), f_stored),
            lambda: f_stored,
        )
    else:
        f0 = vf(t0, y0)
    fs = [f0]
    y_stage = y0
    for c, a in zip(tab.c, tab.a_lower):
        y_stage = _add(y0, prod(_combine(a, fs)))
        fs.append(vf(t0 + float(c) * dt, y_stage))
    if tab.ssal:
        y1 = y_stage  # the last stage was evaluated at y1 itself (b_sol is the last row of a)
    else:
        y1 = _add(y0, prod(_combine(tab.b_sol, fs)))
    y_error = prod(_combine(tab.b_error, fs))
    if y_error is None:
        y_error = jtu.tree_map(jnp.zeros_like, y0)
    ks = [terms.prod(f, control) for f in fs]
    dense_info = dict(y0=y0, y1=y1, k=jtu.tree_map(lambda *k: jnp.stack(k), *ks))
    new_state = (jnp.array(False), fs[-1]) if tab.fsal else None
    return y1, y_error, dense_info, new_state, diffrax.RESULTS.successful


def can_unroll(solver) -> bool:
    tab = getattr(solver, "tableau", None)
    return (
        isinstance(solver, diffrax.AbstractERK)
        and type(tab) is ButcherTableau
        and not tab.implicit
        and float(tab.c1) == 0.0
        and tab.a_diagonal is None
    )


def unrolled(solver):
    """The same explicit RK method with unrolled stages; other solvers are returned unchanged."""
    if not can_unroll(solver) or type(solver) in _CLASSES.values():
        return solver
    cls = type(solver)
    if cls not in _CLASSES:
        _CLASSES[cls] = type("Unrolled" + cls.__name__, (cls,), {"init": _init, "step": _step, "__module__": __name__})
    fields = {f.name: getattr(solver, f.name) for f in dataclasses.fields(solver) if f.init}
    return _CLASSES[cls](**fields)
