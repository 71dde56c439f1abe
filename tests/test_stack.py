import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from helpers import default_setup


def test_offline_stack_equals_online_filter_state():
    system, traj, stack = default_setup()
    ctrl = clx.controllers.OFBComposite()
    sol = clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=6.0,
                       ts=stack.times, rtol=1e-10, atol=1e-12, save_state=True)
    assert int(sol.status) == 0
    # Y_i computed before the run vs Y_df(t_i) integrated inside the closed loop
    np.testing.assert_allclose(sol.stack_Y[0], sol.state.Y_df, rtol=1e-7, atol=1e-9)
    # U_i recorded exactly at t_i equals the torque filter state at t_i
    np.testing.assert_allclose(sol.stack_U[0], sol.state.tau_f, rtol=1e-12, atol=1e-12)
    assert bool(jnp.all(sol.stack_recorded))


def test_lambda_min_known_before_run_and_positive():
    system, traj, stack = default_setup()
    lam = clx.stack_lambda_min(system, traj, stack, 5.0)
    Y = clx.filtered_desired_regressor(system, traj, 5.0, stack.times)
    eig = np.linalg.eigvalsh(sum(np.asarray(Yi).T @ np.asarray(Yi) for Yi in Y))
    assert float(lam) == pytest.approx(eig[0], rel=1e-10)
    assert float(lam) > 0
    # a single instant cannot identify 5 parameters from 2 equations
    assert float(clx.stack_lambda_min(system, traj, clx.Stack(times=[1.0]), 5.0)) < 1e-10


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_only_recorded_entries_take_part():
    """Before t_1 nothing is recorded, so the run equals one with k_theta = 0 (one solver for both:
    the default would run k_theta = 0 on Tsit5)."""
    system, traj, _ = default_setup()
    stack = clx.Stack(times=jnp.linspace(2.0, 5.0, 10))
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=1.9, rtol=1e-7, atol=1e-9, solver="kencarp5")
    a = clx.simulate(system, clx.controllers.FSFB(k_theta=1.0), traj, stack, **kw)
    b = clx.simulate(system, clx.controllers.FSFB(k_theta=0.0), traj, stack, **kw)
    np.testing.assert_allclose(a.theta_hat, b.theta_hat, rtol=1e-9, atol=1e-12)
    assert not bool(jnp.any(a.stack_recorded))
    # ...and once t_1 is passed they differ
    kw["t1"] = 4.0
    a = clx.simulate(system, clx.controllers.FSFB(k_theta=1.0), traj, stack, **kw)
    b = clx.simulate(system, clx.controllers.FSFB(k_theta=0.0), traj, stack, **kw)
    assert float(jnp.max(jnp.abs(a.theta_hat[-1] - b.theta_hat[-1]))) > 1e-3


@pytest.mark.slow  # ~30 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_refreshed_stack_swaps_completed_windows():
    system, traj, _ = default_setup()
    period = 4.0
    stack = clx.Stack(times=jnp.linspace(0.5, 2.0, 4), refresh=clx.Refresh(period=period))
    ctrl = clx.controllers.FSFB()
    sol = clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=9.0,
                       ts=jnp.linspace(0.0, 9.0, 91), rtol=1e-10, atol=1e-12, save_state=True)
    assert sol.stack_U.shape[0] == 3  # windows starting at 0.5, 4.5, 8.5
    np.testing.assert_array_equal(np.asarray(sol.stack_recorded), [[1] * 4, [1] * 4, [1, 0, 0, 0]])
    # each window's regressors are Y_df at the shifted instants
    shifted = clx.filtered_desired_regressor(system, traj, ctrl.beta, np.asarray(stack.times) + period)
    np.testing.assert_allclose(sol.stack_Y[1], shifted, rtol=1e-9, atol=1e-12)
    memory = clx.StackMemory(Y=sol.stack_Y, U=sol.stack_U, rho=jnp.zeros((3, 4)), recorded=sol.stack_recorded)
    assert int(memory.active_window()) == 1  # window 2 is incomplete: window 1 stays active
    # a refreshed run differs from the fixed one only after the first refresh completes
    fixed = clx.simulate(system, ctrl, traj, clx.Stack(times=stack.times), q0=jnp.array([0.3, -0.3]),
                         theta_hat0=jnp.zeros(5), t1=9.0, ts=jnp.linspace(0.0, 9.0, 91), rtol=1e-10, atol=1e-12)
    before = np.asarray(sol.ts) <= 6.0
    np.testing.assert_allclose(sol.theta_hat[before], fixed.theta_hat[before], rtol=1e-8, atol=1e-10)
    assert float(jnp.max(jnp.abs(sol.theta_hat[-1] - fixed.theta_hat[-1]))) > 1e-6


def test_bad_stack_times_rejected():
    with pytest.raises(ValueError, match="strictly increasing"):
        clx.Stack(times=[1.0, 0.5])
    with pytest.raises(ValueError, match="> 0"):
        clx.Stack(times=[0.0, 1.0])
    with pytest.raises(ValueError, match="period"):
        clx.Stack(times=[1.0, 3.0], refresh=clx.Refresh(period=1.0))


# --- the schedule: near-coincident recording instants, window starts and save times (issue 10.1) --

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from clx._misc import errors_as_nan  # noqa: E402
from clx.stacks._stack import rank_deficient, schedule, segments, stack_rank_deficient  # noqa: E402

ISSUE_STACK = dict(times=np.linspace(0.314159265, 6.283185307, 20), period=6.283185307)  # issue 10, item 1


@st.composite
def schedules(draw):
    """A stack (fixed or refreshed), a final time and a save grid, drawn to make event times meet:
    periods equal to the last instant or barely above the span, t1 and save times on an instant or
    an ulp away from it."""
    N = draw(st.integers(1, 6))
    first = draw(st.floats(1e-3, 3.0))
    gaps = draw(st.lists(st.one_of(st.floats(1e-6, 2.0), st.sampled_from([1e-9, 0.1, np.pi / 10])), min_size=N - 1,
                         max_size=N - 1))
    times = first + np.cumsum([0.0] + gaps)
    span = times[-1] - times[0]
    period = draw(st.one_of(
        st.none(),
        st.just(float(times[-1])) if span < times[-1] else st.none(),  # window k ends where shift k+1 starts
        # at most ~200 windows before t1 = 60 (a period of 1e-9 after a one-instant stack would ask for 6e10)
        st.floats(1e-9, 1e-6).map(lambda d: (span if span > 0.3 else span + 0.3) + d),
        st.floats(0.3, 8.0).map(lambda d: span + d),
    ))
    instants = times if period is None else (times[None, :] + period * np.arange(12)[:, None]).reshape(-1)
    near = lambda t: draw(st.sampled_from([t, np.nextafter(t, np.inf), np.nextafter(t, -np.inf), t + 1e-12, t - 1e-12]))  # noqa: E731
    t1 = draw(st.one_of(st.floats(0.05, 60.0), st.sampled_from(list(instants)).map(near)))
    t1 = float(max(t1, 1e-3))
    ts = list(np.linspace(0.0, t1, draw(st.integers(1, 40))))
    ts += [near(float(t)) for t in draw(st.lists(st.sampled_from(list(instants)), max_size=6))]
    ts = np.sort(np.clip(ts, 0.0, t1))
    stack = clx.Stack(times=times, refresh=None if period is None else clx.Refresh(period=period))
    return stack, t1, ts


def _expected_recordings(stack, t1):
    """Window k's instant i is recorded iff t_i + k T < t1 (independent count of the windows)."""
    times = np.asarray(stack.times)
    if stack.refresh is None:
        return {(0, i): times[i] for i in range(len(times)) if times[i] < t1}
    T, out, k = stack.refresh.period, {}, 0
    while times[0] + T * k < t1:
        out.update({(k, i): times[i] + T * k for i in range(len(times)) if times[i] + T * k < t1})
        k += 1
    return out


@functools.partial(jax.jit, static_argnums=(0, 2))
def _traced_plan(sched, stack, t1, ts):
    """What simulate's traced program sees: its segments, and the windows' instants as the stack
    filter reads them, with the filter's own check ``saveat.ts <= ts[-1]``."""
    flat = stack.window_times(sched.num_windows).reshape(-1)
    return segments(sched, stack, t1, ts), flat, jnp.all(flat <= flat[-1])


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(schedules())
def test_schedule_properties(case):
    stack, t1, ts = case
    sched = schedule(stack, t1)
    expected = _expected_recordings(stack, t1)
    ((ta, tb, kind, window, slot), save_segment), flat, filter_ok = jax.tree_util.tree_map(
        np.asarray, _traced_plan(sched, stack, t1, jnp.asarray(ts)))
    # boundaries sorted, from 0 to t1; every segment has non-negative length (zero: no step taken)
    assert ta[0] == 0.0 and tb[-1] == t1 and kind[-1] == 2
    assert np.all(tb >= ta) and np.all(ta[1:] == tb[:-1])
    # every instant before t1 is recorded exactly once per window, at its exact (host float64) time
    rec = kind == 0
    pairs = list(zip(window[rec].tolist(), slot[rec].tolist()))
    assert len(pairs) == len(set(pairs)) and set(pairs) == set(expected)
    np.testing.assert_array_equal(tb[rec], [expected[p] for p in pairs])
    # the host route (concrete instants, as simulate builds the table before its jit) is the same table
    host = segments(sched, stack, t1, np.asarray(ts))
    for a, b in zip(jax.tree_util.tree_leaves(host), jax.tree_util.tree_leaves(((ta, tb, kind, window, slot), save_segment))):
        assert isinstance(a, np.ndarray)
        np.testing.assert_array_equal(a, b)
    assert np.all(tb[rec] < t1)
    # consecutive recordings are distinct instants: those segments have positive length
    both = rec[1:] & rec[:-1]
    assert np.all((tb - ta)[1:][both] > 0)
    # save times land on their own segments, unchanged
    np.testing.assert_array_equal(tb[save_segment], ts)
    assert np.all(kind[save_segment] == 1)
    # the windows' instants, as the stack filter reads them in the same program, never pass its end
    # and equal the host's values
    assert bool(filter_ok)
    times, W = np.asarray(stack.times), sched.num_windows
    host = times[None, :] + (0.0 if stack.refresh is None else stack.refresh.period * np.arange(W)[:, None])
    np.testing.assert_array_equal(flat, host.reshape(-1))


def test_refreshed_stack_regressors_are_finite_in_a_traced_run():
    """Issue 10.1's stack at t1 = 60 needs 10 windows: their regressor filter, traced as inside
    simulate, returned NaN (its last save time exceeded its end), and every run ended max_steps at t = 0."""
    system, traj, _ = default_setup()
    stack = clx.Stack(times=ISSUE_STACK["times"], refresh=clx.Refresh(period=ISSUE_STACK["period"]))
    assert schedule(stack, 60.0).num_windows == 10
    with errors_as_nan():
        Y = jax.jit(lambda s: clx.stack_regressors(system, traj, s, 5.0, 10))(stack)
    assert np.all(np.isfinite(np.asarray(Y)))
    np.testing.assert_allclose(Y[0], clx.filtered_desired_regressor(system, traj, 5.0, stack.times), rtol=1e-8, atol=1e-10)


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_near_coincident_events_run():
    """Save times an ulp and 1e-12 away from recording instants and a window's start; t1 an ulp
    after an instant: the run reaches t1 and records each instant before t1 once."""
    system, traj, _ = default_setup()
    stack = clx.Stack(times=[0.3, 0.6, 1.0], refresh=clx.Refresh(period=1.0))  # window k ends at k + 1, next starts at k + 1.3
    t1 = float(np.nextafter(2.6, np.inf))  # just after window 2's second instant
    ts = np.sort(np.r_[np.linspace(0.0, t1, 14), np.nextafter(0.6, -np.inf), 1.0 + 1e-12, 1.3, np.nextafter(2.0, np.inf)])
    sol = clx.simulate(system, clx.controllers.FSFB(), traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5),
                       t1=t1, ts=ts, rtol=1e-8, atol=1e-10)
    assert int(sol.status) == 0 and float(sol.t_end) == t1
    np.testing.assert_array_equal(np.asarray(sol.stack_recorded), [[1, 1, 1], [1, 1, 1], [1, 1, 0]])
    assert np.all(np.isfinite(np.asarray(sol.q)))


@pytest.mark.slow
def test_issue_refreshed_stack_runs_to_60s():
    """The reported case: FSFB default gains, t1 = 60 (ended max_steps at t_end = 0)."""
    system, traj, _ = default_setup()
    stack = clx.Stack(times=ISSUE_STACK["times"], refresh=clx.Refresh(period=ISSUE_STACK["period"]))
    sol = clx.simulate(system, clx.controllers.FSFB(), traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5),
                       t1=60.0)
    assert int(sol.status) == 0 and float(sol.t_end) == 60.0
    recorded = np.asarray(sol.stack_recorded)
    assert recorded.shape == (10, 20) and recorded[:9].all()
    np.testing.assert_array_equal(recorded[9], ISSUE_STACK["times"] + 9 * ISSUE_STACK["period"] < 60.0)
    assert recorded[9, 0]  # 56.863 s, where the run got stuck


# --- lambda_min over what a run records (issue 10.7) ----------------------------------------------


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_lambda_min_stack_counts_only_recorded_instants():
    """Stack (0.5, 1, 3), t1 = 2: the instant 3.0 is never recorded. Two instants give 4 equations
    for 5 parameters, so what is recorded is rank-deficient, although all three are not."""
    system, traj, _ = default_setup()
    stack = clx.Stack(times=[0.5, 1.0, 3.0])
    sol = clx.simulate(system, clx.controllers.FSFB(), traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5),
                       t1=2.0, n_save=5)
    np.testing.assert_array_equal(np.asarray(sol.stack_recorded), [[True, True, False]])
    Y = np.asarray(clx.filtered_desired_regressor(system, traj, 5.0, stack.times))
    eig_recorded = np.linalg.eigvalsh(Y[0].T @ Y[0] + Y[1].T @ Y[1])
    eig_all = np.linalg.eigvalsh(sum(Yi.T @ Yi for Yi in Y))
    assert eig_all[0] > 1e-4  # all three identify theta
    assert abs(float(sol.lambda_min_stack)) <= 1e-12 * eig_recorded[-1]  # 0.0038 before the fix
    assert float(clx.stack_lambda_min(system, traj, stack, 5.0)) == pytest.approx(eig_all[0], rel=1e-8)
    assert abs(float(clx.stack_lambda_min(system, traj, stack, 5.0, t1=2.0))) <= 1e-12 * eig_recorded[-1]
    # the warning helper: before the run from (stack, t1), after it from the recorded entries
    assert stack_rank_deficient(system, traj, stack, 5.0, t1=2.0)
    assert not stack_rank_deficient(system, traj, stack, 5.0)
    assert bool(rank_deficient(sol.stack_Y[0], sol.stack_recorded[0]))
    assert not bool(rank_deficient(sol.stack_Y[0]))


# --- a stack filter known before the run is solved outside the run's program -----------------------

from clx.stacks._stack import _solve_filter  # noqa: E402
from helpers import count_while_loops  # noqa: E402


def filter_loops(system, traj, stack) -> int:
    """The while loops of the stack filter's own diffeqsolve."""
    loops = count_while_loops(jax.make_jaxpr(
        lambda beta: _solve_filter(system, traj, beta, stack.times, 1e-10, 1e-12, 100)
    )(5.0))
    assert loops > 0
    return loops


def test_a_known_stack_filter_equals_the_traced_one():
    """Concrete inputs take the filter's own compiled program; a traced beta keeps it in the
    caller's program. Same solver and tolerances, so the two differ by rounding only."""
    system, traj, stack = default_setup()
    known = clx.filtered_desired_regressor(system, traj, 5.0, stack.times)
    traced = jax.jit(lambda beta: clx.filtered_desired_regressor(system, traj, beta, stack.times))(5.0)
    np.testing.assert_allclose(known, traced, rtol=1e-12, atol=1e-14)
    assert np.max(np.abs(np.asarray(known))) > 0.1
    # a sampled plant (traced theta) does not make the filter unknown: the regressor does not read theta
    inside = jax.jit(lambda theta: clx.filtered_desired_regressor(
        clx.systems.TwoLinkPlanar(theta=theta), traj, 5.0, stack.times))(system.theta)
    np.testing.assert_array_equal(inside, known)


def test_simulate_leaves_a_known_stack_filter_out_of_its_program():
    """With a fixed beta the batch program has exactly the filter's loops fewer than with a traced
    one (``jax.make_jaxpr``: traced only, nothing compiled)."""
    system, traj, stack = default_setup()
    fixed_law = clx.controllers.FSFB()

    def program(traced_beta: bool):
        def run(q0, theta, beta):
            law = clx.controllers.FSFB(beta=beta) if traced_beta else fixed_law
            sol = clx.simulate(clx.systems.TwoLinkPlanar(theta=theta), law, traj, stack, q0=q0,
                               theta_hat0=jnp.zeros(5), t1=6.0, n_save=3)
            return sol.q
        return jax.make_jaxpr(jax.vmap(run, in_axes=(0, 0, None)))(jnp.zeros((2, 2)), jnp.tile(system.theta, (2, 1)), 5.0)

    assert count_while_loops(program(True)) - count_while_loops(program(False)) == filter_loops(system, traj, stack)


def test_an_experiment_with_a_fixed_beta_leaves_the_stack_filter_out_of_its_batch_program(tmp_path):
    """The experiment layer builds its law with the fixed gains as concrete values, so its batch
    program holds the filter only when beta is sampled."""
    import clx.experiments as ex

    def loops(overrides):
        plan = ex.make_plan(ex.load_config("configs/default.yaml", ["n_samples=2", "chunk_size=2", *overrides]), tmp_path)
        return count_while_loops(jax.make_jaxpr(ex.batch_function(plan))(plan.sample_inputs(plan.chunk_indices(0)[0])))

    assert loops(["controller.gains.beta={uniform: [4.0, 6.0]}"]) - loops([]) == filter_loops(*default_setup())
