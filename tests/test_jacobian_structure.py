"""The structural Jacobian pattern read from a jaxpr (``clx.solvers.jacobian_pattern``) against the
non-zeros of ``jax.jacfwd`` at random points, and the block plan Rodas5 builds on it (colours,
block lower-triangular order, solves) against numpy's dense solve; Rodas5 on the pattern against
Rodas5 on the whole dense matrix."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import clx
from clx.solvers import _block_solve as bs
from helpers import all_controllers, default_setup, some_cl_term


def _nonzeros(fun, m, points=8, seed=0):
    """Union over random points of where ``jacfwd(fun)`` is non-zero."""
    keys = jax.random.split(jax.random.PRNGKey(seed), points)
    jac = jax.jit(jax.jacfwd(fun))
    return np.any([np.asarray(jac(jax.random.normal(k, (m,)))) != 0 for k in keys], axis=0)


# Functions with a known dependence structure, one per rule group (m = 6 inputs).
def _arith(z):
    return jnp.stack([z[0] * z[1], jnp.sin(z[2]) + 3.0, z[3] / (1.0 + z[4] ** 2), jnp.where(z[5] > 0, z[5], -z[0]),
                      jnp.maximum(z[1], z[2]), jnp.float64(2.0) * z[3]])


def _matrices(z):
    A = jnp.stack([z[:3], z[3:]])  # 2 x 3
    B = jnp.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    batched = jnp.einsum("bij,bj->bi", jnp.stack([A, 2 * A]), jnp.stack([z[:3], z[3:]]))
    return jnp.concatenate([(A @ B).reshape(-1), A.T.reshape(-1)[::-1], batched.reshape(-1), jnp.sum(A, axis=0),
                            jnp.cumsum(z)[1:3], jnp.split(z, [2])[1][:2]])


def _indexing(z):
    padded = jax.lax.pad(z, 0.0, [(-1, 2, 1)])
    sliced = jax.lax.dynamic_slice(z, (2,), (3,))
    updated = jax.lax.dynamic_update_slice(z, z[:2] * 2, (3,))
    return jnp.concatenate([padded, sliced, updated, jnp.broadcast_to(z[4], (2,)), jnp.expand_dims(z[5], 0)])


def _gather_scatter(z):
    gathered = z[jnp.array([4, 0, 4])]
    written = z.at[0].set(z[0] + z[1]).at[2].set(z[5] * 0.9)
    added = jnp.zeros(3).at[jnp.array([1, 1, 2])].add(z[3:6])
    return jnp.concatenate([gathered, written, added, jnp.take(z, jnp.array([5, 1]) - 1)])


def _loops(z):
    def step(carry, x):
        return carry * 0.5 + x, carry
    carry, ys = jax.lax.scan(step, z[0], z[1:4])
    w = jax.lax.fori_loop(0, 3, lambda i, v: v.at[0].set(v[0] + v[1]).at[1].set(v[1] * 0.9), z[4:6])
    c = jax.lax.cond(z[0] > 0, lambda a: a[0] * a[1], lambda a: a[0], z[2:4])
    return jnp.concatenate([carry[None], ys, w, c[None], jax.jit(lambda a: a[::-1])(z[:2])])


EXACT = [_arith, _matrices, _indexing, _gather_scatter]


@pytest.mark.parametrize("fun", EXACT, ids=lambda f: f.__name__)
def test_pattern_of_each_rule_equals_the_jacobians_nonzeros(fun):
    pattern = clx.solvers.jacobian_pattern(fun, jnp.zeros(6))
    np.testing.assert_array_equal(pattern, _nonzeros(fun, 6))


def test_loops_are_read_to_their_fixed_point():
    """A scan's outputs at every step may depend on every slice of its inputs (the slices are merged),
    so only its per-step outputs ``ys`` (rows 1-3) may hold more than the Jacobian; its final carry,
    the ``fori_loop``, the ``cond`` and the nested ``jit`` are exact."""
    pattern = clx.solvers.jacobian_pattern(_loops, jnp.zeros(6))
    nonzero = _nonzeros(_loops, 6)
    assert np.all(pattern >= nonzero)
    exact = [0, 4, 5, 6, 7, 8]
    np.testing.assert_array_equal(pattern[exact], nonzero[exact])


def test_while_loops_and_transposing_reshapes_keep_every_dependence():
    """A ``while`` whose trip count depends on the input (zero trips included) returns its initial
    carry's dependences too; ``reshape`` with ``dimensions`` transposes first (JAX's jvp of a generic
    ``lax.reduce`` emits it)."""
    def count_down(z):
        _, w = jax.lax.while_loop(lambda c: c[0] > 0, lambda c: (c[0] - 1.0, jnp.sin(c[0]) * jnp.ones(3)),
                                  (jnp.floor(z[0]), z[1:4]))
        return w  # z[1:4] after no trip, a function of z[0] after any

    def reshaped(z):
        m = z.reshape(2, 3)
        return jnp.concatenate([jax.lax.reshape(m, (6,), (1, 0)) * jnp.arange(1.0, 7.0),
                                jax.lax.reduce(m, 0.0, lambda a, b: a * jnp.cos(b) + b, (1,))])

    for fun, m in ((count_down, 4), (reshaped, 6)):
        pattern = clx.solvers.jacobian_pattern(fun, jnp.zeros(m))
        assert np.all(pattern >= _nonzeros(fun, m)), fun.__name__
    zero_trips = clx.solvers.jacobian_pattern(count_down, jnp.zeros(4))  # at z = 0 the loop never runs
    assert np.all(zero_trips[:, 1:] >= np.eye(3, dtype=bool))


def test_the_pattern_holds_at_every_input_not_only_the_one_given():
    """Only ``z``'s shape is read: the permutation ``sort`` applies, known at this ``z``, is not folded
    in; inside ``jit`` (a traced ``z``, as Rodas5 calls it) the pattern is the same."""
    z = jnp.array([3.0, 1.0, 2.0, 6.0, 5.0, 4.0])
    pattern = clx.solvers.jacobian_pattern(jnp.sort, z)
    assert np.all(pattern >= _nonzeros(jnp.sort, 6))
    seen = []
    jax.jit(lambda z: seen.append(clx.solvers.jacobian_pattern(_matrices, z)) or z)(z)
    np.testing.assert_array_equal(seen[0], clx.solvers.jacobian_pattern(_matrices, jnp.zeros(6)))


def test_values_moved_through_references_give_the_full_pattern():
    def through_a_reference(z):
        ref = jax.new_ref(jnp.zeros(3))
        ref[...] = z[:3] * 2.0
        return ref[...]

    np.testing.assert_array_equal(clx.solvers.jacobian_pattern(through_a_reference, jnp.zeros(4)), np.ones((3, 4), bool))


def test_an_operation_without_a_rule_gets_every_dependence_it_could_have():
    def fun(z):
        M = jnp.array([[2.0, 0.5], [0.5, 3.0]]) + jnp.diag(z[:2] ** 2)
        return jnp.concatenate([jnp.linalg.solve(M, z[2:4]), z[4:5], z[jnp.array([5, 5])]])

    pattern = clx.solvers.jacobian_pattern(fun, jnp.zeros(6))
    nonzero = _nonzeros(fun, 6)
    assert np.all(pattern >= nonzero)
    np.testing.assert_array_equal(pattern[2], np.eye(6, dtype=bool)[4])  # untouched rows stay exact


def _closed_loop(ctrl, perturbation=None):
    """The closed loop as ``(m,) -> (m,)`` at ``t = 1.3`` with a recorded CL term, and ``m``."""
    system, traj, _ = default_setup()
    cl = some_cl_term(system, traj, ctrl.beta)
    q0 = jnp.array([0.2, -0.1])
    des0 = clx.desired(system, traj, 0.0, ctrl.needs_regressor_rate)
    state = clx.ClosedLoopState(q=q0, dq=jnp.zeros(2), tau_f=jnp.zeros(2), Y_df=jnp.zeros((2, 5)),
                                ctrl=ctrl.init(clx.measure(ctrl, q0, jnp.zeros(2)), des0, jnp.zeros(5)))
    z, unravel = ravel_pytree(state)
    args = (system, ctrl, traj, cl) + (() if perturbation is None else (perturbation,))
    return (lambda z: ravel_pytree(clx.closed_loop_vector_field(1.3, unravel(z), args))[0]), z.shape[0]


@pytest.mark.parametrize("name", list(all_controllers()))
def test_closed_loop_pattern_holds_every_nonzero_of_the_jacobian(name):
    fun, m = _closed_loop(all_controllers()[name])
    pattern = clx.solvers.jacobian_pattern(fun, jnp.zeros(m))
    nonzero = _nonzeros(fun, m)
    assert np.all(pattern >= nonzero), np.argwhere(nonzero & ~pattern)
    # Extra entries only where a product meets a constant's zeros, which the analysis does not read
    # (diagonal gains, the regressor's zero entries, NoCL's k_theta = 0). Exact where the closed loop
    # fixes the structure for every law: q' = q_dot, Y_df' = beta (Y_d - Y_df).
    eye = np.eye(m, dtype=bool)
    np.testing.assert_array_equal(pattern[0:2], eye[2:4])
    np.testing.assert_array_equal(pattern[6:16], eye[6:16])


def test_closed_loop_pattern_with_every_robustness_input():
    system, _, _ = default_setup()
    levels = dict(noise_rms=1e-3, disturbance_max=0.5, coulomb=0.2, drift=0.1)
    perturbation = clx.Perturbation.from_key(jax.random.PRNGKey(3), levels, system.n, system.p)
    fun, m = _closed_loop(clx.controllers.OFBGradient(), perturbation)
    pattern = clx.solvers.jacobian_pattern(fun, jnp.zeros(m))
    assert np.all(pattern >= _nonzeros(fun, m))


def test_fsfb_plan_is_one_nine_state_block_and_twelve_single_states():
    """Independently of the analysis: FSFB's filters (tau_f, Y_df) feed nothing back, Y_df' depends on
    Y_df alone and tau_f' on the loop and itself, so W is one 9 x 9 block (q, q', theta_hat) and 12
    divisions; 10 tangents instead of 21."""
    fun, m = _closed_loop(clx.controllers.FSFB())
    plan = bs.plan_from_pattern(clx.solvers.jacobian_pattern(fun, jnp.zeros(m)))
    core = [0, 1, 2, 3, 16, 17, 18, 19, 20]  # ravel order: q, dq, tau_f, Y_df, theta_hat
    assert [lv.blocks for lv in plan.levels] == [((0, 9),), ()]
    assert sorted(plan.order[:9]) == core
    assert sorted(plan.order[9:19]) == list(range(6, 16)) and sorted(plan.order[19:]) == [4, 5]
    assert plan.num_colours == 10


def _random_block_pattern(rng, m):
    """A permuted block lower-triangular pattern with random blocks and random couplings."""
    sizes = []
    while sum(sizes) < m:
        sizes.append(int(min(rng.integers(1, 5), m - sum(sizes))))
    P = np.zeros((m, m), bool)
    start = np.cumsum([0] + sizes)
    for b, s in enumerate(sizes):
        P[start[b]:start[b] + s, start[b]:start[b] + s] = rng.random((s, s)) < 0.7
        if s > 1:  # strongly connected: a cycle through the block
            idx = np.arange(start[b], start[b] + s)
            P[np.roll(idx, 1), idx] = True
        P[start[b]:start[b] + s, :start[b]] = rng.random((s, start[b])) < 0.2
    perm = rng.permutation(m)
    return P[np.ix_(perm, perm)]


@pytest.mark.parametrize("seed", range(6))
def test_block_plan_solves_like_a_dense_solve(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(3, 16))
    pattern = _random_block_pattern(rng, m)
    plan = bs.plan_from_pattern(pattern)
    full = plan.pattern
    # colours: no two columns of one colour share a row
    for c in range(plan.num_colours):
        assert full[:, plan.colours == c].sum(axis=1).max() <= 1
    # block lower-triangular in the permuted order, levels' components independent of each other
    Pp = full[np.ix_(plan.order, plan.order)]
    for level in plan.levels:
        stop = level.singles[1]
        allowed = np.zeros((stop - level.start, m), bool)
        allowed[:, :level.start] = True
        for s, e in level.blocks:
            allowed[s - level.start:e - level.start, s:e] = True
        for i in range(level.singles[0], stop):
            allowed[i - level.start, i] = True
        assert not np.any(Pp[level.start:stop] & ~allowed)
    # the Jacobian from the colours' tangents, then W^-1 b, against numpy
    J = np.where(pattern, rng.normal(size=(m, m)), 0.0)
    Jp = J[np.ix_(plan.order, plan.order)]
    compressed = jnp.asarray(np.asarray(plan.seeds(jnp.float64)) @ Jp.T)  # row c: Jp @ seed_c
    np.testing.assert_array_equal(plan.jacobian(compressed), Jp)
    c, b = 0.07, rng.normal(size=m)
    x = bs.factor(plan, jnp.asarray(Jp), c).solve(jnp.asarray(b[plan.order]))
    expected = np.linalg.solve(np.eye(m) - c * J, b)
    np.testing.assert_allclose(np.asarray(x)[plan.inverse_order], expected, rtol=1e-12, atol=1e-12)


def test_take_is_indexing():
    x = jnp.arange(10.0)
    for index in ([0, 1, 2, 7, 8, 3], [9, 0, 5, 2], list(range(10)), []):
        np.testing.assert_array_equal(bs.take(x, np.array(index, int)), np.asarray(x)[np.array(index, int)])


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
@pytest.mark.parametrize("name", ["FSFB", "OFBComposite"])
def test_rodas5_on_the_pattern_agrees_with_rodas5_on_the_dense_matrix(name):
    system, traj, stack = default_setup()
    ctrl = all_controllers()[name]

    def run(structured):
        return clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.4, -0.3]), theta_hat0=jnp.zeros(5), t1=6.0,
                            n_save=7, solver=clx.solvers.Rodas5(variant="rodas5p", structured=structured),
                            rtol=1e-8, atol=1e-10)

    a, b = run(True), run(False)
    assert int(a.status) == int(b.status) == 0 and int(a.num_steps) == int(b.num_steps)
    for field in ("q", "dq", "theta_hat", "tau"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-10, err_msg=field)


def test_the_docs_example_prints_fsfbs_pattern(capsys):
    """docs/controllers.md's example runs as written and prints the pattern the tests above check."""
    text = (pathlib.Path(__file__).parents[1] / "docs" / "controllers.md").read_text()
    start = text.index("```python", text.index("To see what it finds for your law")) + len("```python")
    exec(compile(text[start:text.index("```", start)], "docs/controllers.md", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    printed = np.array([[int(c) for c in line.strip(" []").split()] for line in lines])
    fun, m = _closed_loop(clx.controllers.FSFB())
    np.testing.assert_array_equal(printed, clx.solvers.jacobian_pattern(fun, jnp.zeros(m)).astype(int))
