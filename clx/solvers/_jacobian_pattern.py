"""The structural sparsity pattern of a vector field's Jacobian, read at trace time from the jaxpr
of its Jacobian-vector product: ``pattern[i, j]`` is ``False`` only where output ``i`` cannot depend
on input ``j`` at any input (no sampling; only integer index arithmetic on constants is evaluated).

How: the jvp's jaxpr is interpreted once on dependence sets instead of numbers. Each value's
dependence is a boolean array ``shape + (m,)`` (element by element, on which of the ``m`` input
tangents it may depend); values with none (the primal computation) are skipped. Element-exact
rules for the operations a vector field's tangent goes through (arithmetic, slicing, reshaping,
``dot_general``, reductions, nested ``jit``s; ``gather``, ``scatter`` and dynamic slices whose
indices are known at trace time, computed from the literals and constants; ``scan`` and ``while``
by a fixed point); any other operation is treated as if each output element depended on every
input element it is given (an over-approximation, never an omission); a jaxpr that moves values
through references gives the full pattern. Products are read by structure, not value: ``0 * x``
with a traced or constant zero still counts. So the pattern may have more entries than the
Jacobian's non-zeros, never fewer: a solver that skips its ``False`` entries computes the same
Jacobian.

Used by ``Rodas5`` to take only the Jacobian's coloured columns and to solve its linear systems
block by block (``_block_solve``).
"""

import jax
import jax.numpy as jnp
import numpy as np

from .._misc import is_concrete
from .._types import Array, Float

ELEMENTWISE = frozenset("""
    abs acos acosh add add_any asin asinh atan atan2 atanh cbrt ceil clamp complex conj convert_element_type copy copy_p
    cos cosh digamma div erf erf_inv erfc exp exp2 expm1 floor imag integer_pow is_finite lgamma log log1p logistic max
    min mul neg nextafter pow real reduce_precision rem round rsqrt select_n sign sin sinh sqrt square sub tan tanh
""".split())
REDUCTIONS = frozenset("reduce_sum reduce_max reduce_min reduce_prod reduce_and reduce_or argmax argmin".split())
CUMULATIVE = frozenset("cumsum cumprod cummax cummin cumlogsumexp".split())


def _shape(v) -> tuple:
    return tuple(getattr(v.aval, "shape", ()))


def _zeros(shape, m):
    return np.zeros(tuple(shape) + (m,), bool)


def _conservative(eqn, deps, m):
    """Every output element depends on every input element given to the operation."""
    seen = np.zeros(m, bool)
    for d in deps:
        if d is not None:
            seen |= d.reshape(-1, m).any(axis=0)
    return [np.broadcast_to(seen, _shape(v) + (m,)).copy() for v in eqn.outvars]


def _full(d, shape, m):
    return _zeros(shape, m) if d is None else d


def _known_ints(variables, known):
    """The values of scalar index operands known at trace time, or None."""
    values = [known(v) for v in variables]
    return None if any(x is None for x in values) else [int(np.asarray(x)) for x in values]


def _by_value(fn, deps, shapes, m):
    """Dependences of a linear indexing operation, from running it on the dependences as numbers
    (non-negative, so nothing cancels), batched over the ``m`` input tangents."""
    operands = [_full(d, s, m).astype(np.float64) for d, s in zip(deps, shapes)]
    with jax.ensure_compile_time_eval():
        out = jax.vmap(fn, in_axes=-1, out_axes=-1)(*operands)
    return np.asarray(out) > 0


def _indexing_rule(eqn, deps, m, known):
    """Exact rules for ``gather`` and ``scatter`` whose indices are known at trace time."""
    name, p = eqn.primitive.name, eqn.params
    shapes = [_shape(v) for v in eqn.invars]
    indices = known(eqn.invars[1])
    if indices is None or deps[1] is not None:
        return None
    if name == "gather":
        kw = dict(dimension_numbers=p["dimension_numbers"], slice_sizes=p["slice_sizes"], mode=p["mode"],
                  fill_value=0.0, indices_are_sorted=p["indices_are_sorted"], unique_indices=p["unique_indices"])
        return [_by_value(lambda x: jax.lax.gather(x, indices, **kw), deps[:1], shapes[:1], m)]
    kw = dict(dimension_numbers=p["dimension_numbers"], indices_are_sorted=p["indices_are_sorted"],
              unique_indices=p["unique_indices"], mode=p["mode"])
    if name == "scatter-add":
        fn = lambda x, u: jax.lax.scatter_add(x, indices, u, **kw)
    elif name == "scatter":  # written places: the updates' (all of them, if an index repeats); others: the operand's
        def fn(x, u):
            written = jax.lax.scatter(jnp.zeros_like(x), indices, jnp.ones_like(u), **kw)
            return x * (1.0 - written) + jax.lax.scatter_add(jnp.zeros_like(x), indices, u, **kw)
    else:
        return None
    return [_by_value(fn, [deps[0], deps[2]], [shapes[0], shapes[2]], m)]


def _pad(d, config, shape_out, m):
    out = _zeros(shape_out, m)
    index = []
    for axis, (lo, _, interior) in enumerate(config):
        pos = lo + np.arange(d.shape[axis]) * (interior + 1)
        index.append(pos)
    grids = np.meshgrid(*index, indexing="ij") if index else []
    keep = np.ones(d.shape[:-1], bool)
    for axis, g in enumerate(grids):
        keep &= (g >= 0) & (g < shape_out[axis])
    out[tuple(g[keep] for g in grids)] = d[keep]
    return out


def _dot_general(eqn, deps, m):
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lhs, rhs = eqn.invars[:2]
    nl, nr = len(_shape(lhs)), len(_shape(rhs))
    letters = iter("abcdefghijklmnopqrstuvwxy")
    l_sub = [next(letters) for _ in range(nl)]
    r_sub = [None] * nr
    for i, j in zip((*lc, *lb), (*rc, *rb)):
        r_sub[j] = l_sub[i]
    r_sub = [s if s is not None else next(letters) for s in r_sub]
    out_sub = [l_sub[i] for i in lb] + [l_sub[i] for i in range(nl) if i not in lc and i not in lb]
    out_sub += [r_sub[j] for j in range(nr) if j not in rc and j not in rb]
    spec = f"{''.join(l_sub)}z,{''.join(r_sub)}->{''.join(out_sub)}z"
    spec_r = f"{''.join(l_sub)},{''.join(r_sub)}z->{''.join(out_sub)}z"
    out = _zeros(_shape(eqn.outvars[0]), m)
    if deps[0] is not None:
        out |= np.einsum(spec, deps[0].astype(np.float64), np.ones(_shape(rhs))) > 0
    if deps[1] is not None:
        out |= np.einsum(spec_r, np.ones(_shape(lhs)), deps[1].astype(np.float64)) > 0
    return [out]


CALLS = frozenset("pjit jit closed_call core_call checkpoint remat custom_jvp_call custom_vjp_call".split())


def _sub_jaxpr(eqn):
    """The called jaxpr and its constants of a call (``jit``, ``custom_jvp_call``, ``checkpoint``, ...)
    that maps the operation's operands to its results one for one; None for anything else."""
    if eqn.primitive.name not in CALLS:
        return None
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        sub = eqn.params.get(key)
        if sub is None:
            continue
        jaxpr = getattr(sub, "jaxpr", sub)
        if hasattr(jaxpr, "eqns") and len(jaxpr.invars) == len(eqn.invars) and len(jaxpr.outvars) == len(eqn.outvars):
            return jaxpr, getattr(sub, "consts", ())
    return None


def _or(a, b):
    if a is None:
        return b
    if b is None:
        return a
    return a | b


def _same(a, b):
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


def _fixed_point(body, consts, carry, extra, m):
    """A loop body's outputs at the fixed point of its carry, and that carry (the initial carry's
    dependences with every iteration's: what the loop returns after any number of iterations, none
    included). The carry grows monotonically until an iteration adds nothing."""
    while True:
        outs = interpret(body.jaxpr, [*consts, *carry, *extra], m, body.consts)
        grown = [_or(c, o) for c, o in zip(carry, outs[: len(carry)])]
        if all(_same(a, b) for a, b in zip(grown, carry)):
            return outs, carry
        carry = grown


def _loop_rule(eqn, deps, m):
    name, p = eqn.primitive.name, eqn.params
    if name == "scan":
        nc, nk = p["num_consts"], p["num_carry"]
        xs = [None if d is None else d.any(axis=0) for d in deps[nc + nk:]]
        outs, carry = _fixed_point(p["jaxpr"], deps[:nc], deps[nc:nc + nk], xs, m)
        ys = [None if o is None else np.broadcast_to(o, _shape(v) + (m,)).copy()
              for o, v in zip(outs[nk:], eqn.outvars[nk:])]
        return [*(outs[:nk] if p["length"] > 0 else carry), *ys]  # a scan of length >= 1 returns a body output
    if name == "while":
        cn, bn = p["cond_nconsts"], p["body_nconsts"]
        return _fixed_point(p["body_jaxpr"], deps[cn:cn + bn], deps[cn + bn:], [], m)[1]  # may run zero times
    if name == "cond":
        outs = [None] * len(eqn.outvars)
        for branch in p["branches"]:
            outs = [_or(a, b) for a, b in zip(outs, interpret(branch.jaxpr, deps[1:], m, branch.consts))]
        return outs
    return None


def _rule(eqn, deps, m, known):
    """Output dependences of one operation with at least one dependent input (``known``: a
    variable's value when known at trace time, else None)."""
    name, p = eqn.primitive.name, eqn.params
    out_shapes = [_shape(v) for v in eqn.outvars]
    if name in ELEMENTWISE:
        out = _zeros(out_shapes[0], m)
        for d in deps:
            if d is not None:
                out |= np.broadcast_to(d, out.shape)
        return [out]
    d = _full(deps[0], _shape(eqn.invars[0]), m)
    if name == "broadcast_in_dim":
        dims = p["broadcast_dimensions"]
        shape = [1] * len(p["shape"])
        for i, axis in enumerate(dims):
            shape[axis] = d.shape[i]
        return [np.broadcast_to(d.reshape(tuple(shape) + (m,)), tuple(p["shape"]) + (m,)).copy()]
    if name == "reshape":  # ``dimensions``: transpose first (JAX's jvp of a generic reduce emits it)
        if p.get("dimensions") is not None:
            d = np.transpose(d, (*p["dimensions"], d.ndim - 1))
        return [d.reshape(out_shapes[0] + (m,))]
    if name == "squeeze":
        return [d.reshape(out_shapes[0] + (m,))]
    if name == "transpose":
        return [np.transpose(d, (*p["permutation"], d.ndim - 1))]
    if name == "rev":
        return [np.flip(d, axis=tuple(p["dimensions"]))]
    if name == "slice":
        strides = p["strides"] or (1,) * len(p["start_indices"])
        return [d[tuple(slice(s, e, k) for s, e, k in zip(p["start_indices"], p["limit_indices"], strides))]]
    if name == "concatenate":
        return [np.concatenate([_full(x, _shape(v), m) for x, v in zip(deps, eqn.invars)], axis=p["dimension"])]
    if name == "stack":
        return [np.stack([_full(x, _shape(v), m) for x, v in zip(deps, eqn.invars)], axis=p["axis"])]
    if name == "split":
        cuts = np.cumsum(p["sizes"])[:-1]
        return list(np.split(d, cuts, axis=p["axis"]))
    if name == "pad" and deps[1] is None:
        return [_pad(d, p["padding_config"], out_shapes[0], m)]
    if name in REDUCTIONS:
        return [d.any(axis=tuple(p["axes"]))]
    if name in CUMULATIVE:
        axis = p["axis"]
        x = np.flip(d, axis) if p.get("reverse") else d
        x = np.logical_or.accumulate(x, axis=axis)
        return [np.flip(x, axis) if p.get("reverse") else x]
    if name == "dot_general":
        return _dot_general(eqn, deps, m)
    if name == "dynamic_slice" and all(x is None for x in deps[1:]):
        starts = _known_ints(eqn.invars[1:], known)
        if starts is not None:
            sizes = p["slice_sizes"]
            starts = [min(max(s, 0), n - k) for s, n, k in zip(starts, d.shape, sizes)]
            return [d[tuple(slice(s, s + k) for s, k in zip(starts, sizes))].copy()]
    if name == "dynamic_update_slice" and all(x is None for x in deps[2:]):
        starts = _known_ints(eqn.invars[2:], known)
        if starts is not None:
            u = _full(deps[1], _shape(eqn.invars[1]), m)
            starts = [min(max(s, 0), n - k) for s, n, k in zip(starts, d.shape, u.shape)]
            out = d.copy()
            out[tuple(slice(s, s + k) for s, k in zip(starts, u.shape))] = u
            return [out]
    if name in ("gather", "scatter", "scatter-add"):
        indexed = _indexing_rule(eqn, deps, m, known)
        if indexed is not None:
            return indexed
    looped = _loop_rule(eqn, deps, m)  # before calls: a scan's body also maps its operands one for one
    if looped is not None:
        return looped
    sub = _sub_jaxpr(eqn)
    if sub is None:
        return _conservative(eqn, deps, m)
    jaxpr, consts = sub
    return interpret(jaxpr, deps, m, consts, [known(v) for v in eqn.invars])


KNOWN_MAX_SIZE = 4096  # values computed at trace time (index arithmetic) up to this many elements
HARMLESS_EFFECTS = ("Debug", "IO", "Callback", "Ordered")  # effects that move no value between operations


class Unreadable(Exception):
    """The jaxpr moves values through state (references) the interpreter does not follow."""


def _check_effects(eqn):
    for effect in eqn.effects:
        if not any(word in type(effect).__name__ for word in HARMLESS_EFFECTS):
            raise Unreadable(f"{eqn.primitive.name}: {type(effect).__name__}")


def _evaluate(eqn, values):
    """The outputs of an operation on known values, or None: only integer and boolean results (index
    arithmetic), without effects, up to ``KNOWN_MAX_SIZE`` elements."""
    if eqn.effects or not all(np.issubdtype(v.aval.dtype, np.integer) or v.aval.dtype == bool for v in eqn.outvars):
        return None
    if sum(int(np.prod(_shape(v))) for v in eqn.outvars) > KNOWN_MAX_SIZE:
        return None
    try:
        with jax.ensure_compile_time_eval():
            out = eqn.primitive.bind(*values, **eqn.params)
    except Exception:  # an operation that cannot run eagerly: its value stays unknown
        return None
    return [np.asarray(o) for o in (out if eqn.primitive.multiple_results else [out])]


def interpret(jaxpr, in_deps: list, m: int, consts=(), in_values=None) -> list:
    """Dependences of ``jaxpr``'s outputs from its inputs' (``None``: depends on nothing).
    ``consts``, ``in_values``: the values of its constants and inputs, where known at trace time
    (``None`` or a tracer: unknown); they resolve indices."""
    env = dict(zip(jaxpr.invars, in_deps))
    values = {}
    for v, c in zip(jaxpr.constvars, consts):
        if is_concrete(c):
            values[v] = np.asarray(c)
    for v, x in zip(jaxpr.invars, in_values or ()):
        if x is not None:
            values[v] = x

    def read(v):
        return None if hasattr(v, "val") else env.get(v)

    def known(v):
        return np.asarray(v.val) if hasattr(v, "val") else values.get(v)

    for eqn in jaxpr.eqns:
        _check_effects(eqn)
        deps = [read(v) for v in eqn.invars]
        if all(d is None for d in deps):
            operands = [known(v) for v in eqn.invars]
            if all(x is not None for x in operands):
                outs = _evaluate(eqn, operands)
                values.update(zip(eqn.outvars, outs or ()))
            continue
        for v, d in zip(eqn.outvars, _rule(eqn, deps, m, known)):
            env[v] = d
    return [read(v) for v in jaxpr.outvars]


def jacobian_pattern(fun, z: Float[Array, " m"]) -> np.ndarray:
    """Boolean ``(k, m)`` structural pattern of ``d fun / d z`` for ``fun: (m,) -> (k,)``, valid at
    every ``z`` (only ``z``'s shape and dtype are read; ``z`` may be a tracer). What ``fun`` closes
    over is held fixed: a concrete closed-over value may resolve an index, a traced one does not. A
    jaxpr that moves values through references gives the full pattern."""
    (m,) = z.shape
    closed = jax.make_jaxpr(lambda z, dz: jax.jvp(fun, (z,), (dz,))[1])(z, z)
    k = int(np.prod(_shape(closed.jaxpr.outvars[0])))
    try:
        (out,) = interpret(closed.jaxpr, [None, np.eye(m, dtype=bool)], m, closed.consts)
    except Unreadable:
        return np.ones((k, m), bool)
    return np.zeros((k, m), bool) if out is None else out.reshape(k, m)
