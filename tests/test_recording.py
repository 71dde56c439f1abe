"""Recording policies and what a recording sees.

The policies against independent numpy implementations of their rules, fed the same candidates
(random ones, then a run's own); the fixed instants' stack read back from the run's saved states;
a law that sees the event (time, stack) and changes its own state there; the acceleration-based
CL baseline, whose entries satisfy ``U_i = Y_i theta`` because it records the measured
acceleration's regressor and the raw torque.

Compiled programs (t1 <= 4 s, all Tsit5): FSFB on the fixed stack; FSFB (k_theta = 0) with SingularValueMax; the counting law with
SlidingWindow; AccelCL with SingularValueMax, alone and as a config's batch.
"""

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from clx.stacks import SingularValueMax, SlidingWindow, StackEntry, ThresholdNovelty
from helpers import AbstractEstimateStateLaw, assert_refused

SYSTEM, TRAJ = clx.systems.TwoLinkPlanar(), clx.trajectories.SinusoidRamp()
N, P = 2, 5


# --- the rules, by hand (numpy) ----------------------------------------------------------------
def lam_min(Ys):
    A = sum((Y.T @ Y for Y in Ys), np.zeros((P, P)))
    return np.linalg.eigvalsh(A)[0]


def sv_max_numpy(candidates, capacity, novelty=0.0):
    """Chowdhary-Johnson selection: fill, then the best single replacement if it raises lambda_min."""
    slots, times, last = [None] * capacity, [np.nan] * capacity, None
    for t, Y in candidates:
        if novelty > 0 and last is not None and np.sum((Y - slots[last]) ** 2) / np.sum(Y**2) < novelty:
            continue
        empty = [k for k, S in enumerate(slots) if S is None]
        if empty:
            j = empty[0]
        else:
            swapped = [lam_min(slots[:k] + [Y] + slots[k + 1:]) for k in range(capacity)]
            j = int(np.argmax(swapped))
            if not swapped[j] > lam_min(slots):
                continue
        slots[j], times[j], last = Y, t, j
    return slots, np.array(times)


def threshold_numpy(candidates, capacity, sigma_min, torque_min, distance_min, lambda_stop):
    slots, times, stopped = [], [], False
    for t, Y, U in candidates:
        if stopped or len(slots) == capacity:
            continue
        sigma = np.linalg.svd(Y, compute_uv=False).min()
        far = all(np.linalg.norm(Y - S) >= distance_min for S in slots)
        if sigma >= sigma_min and np.linalg.norm(U) >= torque_min and far:
            slots.append(Y)
            times.append(t)
            stopped = lam_min(slots) >= lambda_stop
    return slots, np.array(times + [np.nan] * (capacity - len(times)))


def run_policy(policy, Ys, Us, ts, capacity):
    """The policy's own update over the candidates, as the simulation calls it (lax.scan)."""
    memory = clx.StackMemory.empty(jnp.zeros((1, capacity, N, P)), with_times=True)

    def step(carry, x):
        memory, state = carry
        Y, U, t = x
        memory, state, _ = policy.update(memory, state, StackEntry(Y=Y, U=U, rho=jnp.zeros(())), t,
                                         jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))
        return (memory, state), None

    (memory, _), _ = jax.lax.scan(step, (memory, policy.init(memory)), (Ys, Us, ts))
    return memory


def random_candidates(count=40, seed=0):
    rng = np.random.default_rng(seed)
    Ys = rng.normal(size=(count, N, P)) * rng.uniform(0.2, 2.0, size=(count, 1, 1))
    return Ys, rng.normal(size=(count, N)), np.arange(1, count + 1) * 0.1


@pytest.mark.parametrize("novelty", [0.0, 0.5])
def test_singular_value_max_is_the_numpy_rule_on_random_candidates(novelty):
    Ys, Us, ts = random_candidates()
    memory = run_policy(SingularValueMax(novelty=novelty), Ys, Us, ts, capacity=6)
    slots, times = sv_max_numpy(list(zip(ts, Ys)), 6, novelty)
    np.testing.assert_array_equal(np.asarray(memory.times[0]), times)  # the same candidate in every slot
    np.testing.assert_array_equal(np.asarray(memory.Y[0]), np.stack(slots))
    assert np.sum(np.isin(times, ts[:6])) < 6  # replacements happened
    np.testing.assert_allclose(clx.lambda_min(memory.Y[0], memory.recorded[0]), lam_min(slots), rtol=1e-12)


def test_threshold_novelty_and_sliding_window_are_their_numpy_rules():
    Ys, Us, ts = random_candidates(seed=1)
    rule = dict(sigma_min=1.0, torque_min=0.8, distance_min=4.0, lambda_stop=2.0)  # each threshold binds here
    for loose in (None, "sigma_min", "torque_min", "distance_min"):
        r = rule if loose is None else dict(rule, **{loose: 0.0})
        memory = run_policy(ThresholdNovelty(**r), Ys, Us, ts, capacity=8)
        slots, times = threshold_numpy(list(zip(ts, Ys, Us)), 8, **r)
        np.testing.assert_array_equal(np.asarray(memory.times[0]), times, err_msg=str(loose))
        np.testing.assert_array_equal(np.asarray(memory.Y[0, : len(slots)]), np.stack(slots))
        assert 1 < len(slots) < 8 and lam_min(slots) >= 2.0  # it stopped on lambda_min, not on a full stack
    window = run_policy(SlidingWindow(), Ys, Us, ts, capacity=8)
    np.testing.assert_array_equal(np.sort(np.asarray(window.times[0])), ts[-8:])


def test_fixed_instants_record_each_instant_into_its_own_slot():
    """Read back from the run: U_i = tau_f(t_i) from the state saved at t_i, Y_i the offline
    Y_df(t_i), every slot recorded (a stack without a policy records through FixedInstants)."""
    times = np.array([0.3, 0.7, 1.1, 1.6, 2.2, 2.9])
    ts = np.union1d(times, np.linspace(0.0, 3.0, 7))
    law, stack = clx.controllers.FSFB(), clx.Stack(times=times)
    assert stack.recording_policy == clx.stacks.FixedInstants() and not stack.online
    sol = clx.simulate(SYSTEM, law, TRAJ, stack, q0=jnp.array([0.2, -0.1]), theta_hat0=jnp.zeros(P), t1=3.0,
                       ts=ts, solver="tsit5")  # the quicker program to compile; the stack is the point
    np.testing.assert_array_equal(np.asarray(sol.stack_U[0]), np.asarray(sol.tau_f)[np.searchsorted(ts, times)])
    np.testing.assert_array_equal(sol.stack_Y, clx.stack_regressors(SYSTEM, TRAJ, stack, law.beta))
    assert bool(np.all(np.asarray(sol.stack_recorded))) and sol.stack_times is None


def test_singular_value_max_in_a_run_is_the_numpy_rule_on_the_runs_candidates():
    """k_theta = 0: the stack does not act back on the loop, so the candidates (Y_df(t), tau_f(t)
    at each candidate instant, saved by the same run) are known, and the rule by hand picks the
    same slots and lambda_min."""
    candidates = np.round(np.arange(1, 60) * 0.05, 10)
    stack = clx.Stack(times=candidates, policy=SingularValueMax(), capacity=7)
    sol = clx.simulate(SYSTEM, clx.controllers.FSFB(k_theta=0.0), TRAJ, stack, q0=jnp.array([0.3, -0.2]),
                       theta_hat0=jnp.zeros(P), t1=3.0, ts=candidates, save_state=True)
    Y_df = np.asarray(sol.state.Y_df)
    slots, times = sv_max_numpy(list(zip(candidates, Y_df)), 7)
    np.testing.assert_array_equal(np.asarray(sol.stack_times[0]), times)
    np.testing.assert_array_equal(np.asarray(sol.stack_Y[0]), np.stack(slots))
    np.testing.assert_array_equal(np.asarray(sol.stack_U[0]), np.asarray(sol.tau_f)[np.searchsorted(candidates, times)])
    np.testing.assert_allclose(sol.lambda_min_stack, lam_min(slots), rtol=1e-12)
    assert np.sum(times > 7 * 0.05) > 2  # it replaced early entries


class CountingLaw(AbstractEstimateStateLaw):
    """A PD law (no adaptation) whose state counts what its recordings saw: how many it kept
    (``after_record``), the last instant, and how many entries the stack held before it."""

    kp: jax.Array = eqx.field(converter=jnp.asarray, default=20.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)

    uses_velocity: ClassVar[bool] = True

    def init(self, meas, des, theta_hat0):
        return jnp.zeros(3)

    def theta_hat(self, state, meas, des):
        return jnp.zeros(P)

    def control(self, t, state, meas, des, filters, cl):
        return self.kp * (des.qd - meas.q) + self.kp * (des.dqd - meas.dq), jnp.zeros(3)

    def after_record(self, state, event, recorded):
        return jnp.stack([state[0] + recorded, event.t, jnp.sum(event.memory.recorded)])

    def error_vector(self, state, q, dq, des, theta):
        return des.qd - q

    def kappa(self, m1, m2, n, p):
        return jnp.ones(())


def test_a_law_sees_the_instant_and_the_stack_and_changes_its_own_state():
    candidates = np.array([0.2, 0.5, 0.9, 1.4, 1.5])
    stack = clx.Stack(times=candidates, policy=SlidingWindow(), capacity=3)
    sol = clx.simulate(SYSTEM, CountingLaw(), TRAJ, stack, q0=jnp.zeros(2), theta_hat0=jnp.zeros(P), t1=2.0)
    kept, last_t, held_before = np.asarray(sol.final_state.ctrl)
    assert (kept, last_t, held_before) == (5.0, 1.5, 3.0)


def test_accel_cl_records_the_measured_acceleration_and_raw_torque():
    """``U_i = Y(q, q', q'')(t_i) theta`` for every entry (no floor), and theta_hat converges."""
    candidates = np.round(np.arange(1, 80) * 0.05, 10)
    stack = clx.Stack(times=candidates, policy=SingularValueMax(), capacity=10)
    sol = clx.simulate(SYSTEM, clx.controllers.AccelCL(), TRAJ, stack, q0=jnp.array([0.3, -0.2]),
                       theta_hat0=jnp.zeros(P), t1=4.0, ts=candidates, solver="tsit5")
    Y, U = np.asarray(sol.stack_Y[0]), np.asarray(sol.stack_U[0])
    np.testing.assert_allclose(np.einsum("inp,p->in", Y, SYSTEM.theta), U, rtol=0, atol=1e-12)
    at = np.searchsorted(candidates, np.asarray(sol.stack_times[0]))
    np.testing.assert_array_equal(U, np.asarray(sol.tau)[at])  # the raw torque, not tau_f
    assert float(np.linalg.norm(sol.theta_tilde[-1])) < 1e-3 * float(np.linalg.norm(SYSTEM.theta))


def test_an_online_stack_needs_a_capacity_and_no_refresh():
    with pytest.raises(ValueError, match="capacity >= 1"):
        clx.Stack(times=[0.5, 1.0], policy=SingularValueMax())
    with pytest.raises(ValueError, match="online policy"):
        clx.Stack(times=[0.5, 1.0], policy=SlidingWindow(), capacity=2, refresh=clx.Refresh(period=2.0))
    with pytest.raises(ValueError, match="capacity is for"):
        clx.Stack(times=[0.5, 1.0], capacity=2)


CONFIG = {
    "name": "online", "n_samples": 3, "t1": 2.0, "system": {"name": "two_link_planar"},
    "controller": {"name": "accel_cl"},
    "stack": {"times": {"linspace": [0.1, 1.9, 19]}, "policy": {"name": "singular_value_max"}, "capacity": 6},
    "sampling": {"q0": {"uniform": [-0.3, 0.3]}, "theta": {"relative_uniform": 0.2}},
    "solver": {"method": "tsit5"},
    "output": {"plots": False, "n_save": 21},
}


@pytest.mark.slow  # a whole clx run (the policies' rules are checked against numpy in the default set)
def test_a_config_runs_an_online_policy_and_tables_the_instants_it_chose(tmp_path):
    from clx.experiments import load, run

    table = load(run(CONFIG, tmp_path / "out", progress=False)).table
    times = table[[f"stack_t_{k}" for k in range(6)]].to_numpy()
    assert table["stack_count"].tolist() == np.sum(~np.isnan(times), axis=1).tolist() == [6, 6, 6]
    assert np.all(np.isin(times, np.linspace(0.1, 1.9, 19))) and np.any(times > 0.6)  # replaced early entries
    assert np.all(table["lambda_min_stack"] > 0)


@pytest.mark.parametrize("stack, path, fragments", [
    ({"policy": {"name": "svd_max"}, "capacity": 4}, "stack.policy", ["unknown policy 'svd_max'", "singular_value_max"]),
    ({"policy": {"name": "threshold_novelty", "sigma": 1.0}, "capacity": 4}, "stack.policy",
     ["unknown parameter 'sigma'", "sigma_min, torque_min, distance_min, lambda_stop"]),
    ({"policy": {"name": "singular_value_max"}}, "stack.capacity", ["capacity >= 1"]),
    ({"capacity": 4}, "stack.capacity", ["capacity is for"]),
    ({"policy": {"name": "sliding_window"}, "capacity": 4, "refresh": {"period": 5.0}}, "stack.policy",
     ["online policy"]),
])
def test_bad_stack_policies_are_refused_by_key_path(stack, path, fragments):
    assert_refused(dict(CONFIG, stack={"times": {"linspace": [0.1, 1.9, 19]}, **stack}), path, fragments)
