"""The region's criterion apart from the floor, and actuator saturation (issue 27)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from clx.simulation._attraction import attraction_metrics
from clx.simulation._saturation import saturate

TS = jnp.linspace(0.0, 10.0, 101)


def _judge(e, status=0):
    out = attraction_metrics(TS, jnp.asarray(e), jnp.asarray(status), ball=0.05, settle_time=5.0)
    return bool(out["attracted"]), float(out["e_tail_max"])


def test_a_run_at_the_parameter_floor_is_attracted_and_a_diverging_or_stalled_one_is_not():
    floor = 1.0 * jnp.exp(-2.0 * TS) + 3e-3  # converges to the floor's residual: e_final 3e-3 > 0.01 |e(0)| fails
    attracted, tail = _judge(floor)
    assert attracted and tail == pytest.approx(float(floor[50]), rel=1e-12)
    assert not _judge(1.0 * jnp.exp(0.5 * TS))[0]  # growing
    assert not _judge(jnp.where(TS < 9.0, floor, jnp.nan), status=2)[0]  # diverged (status)
    stalled = jnp.maximum(1.0 - 0.05 * TS, 0.6)  # saturated: creeps, never reaches the ball
    assert not _judge(stalled)[0]
    leaves = jnp.where(TS > 8.0, 0.2, floor)  # enters the ball, then leaves it
    assert not _judge(leaves)[0]


def test_saturate_clips_per_joint_and_none_is_the_identity():
    tau = jnp.array([3.0, -7.0])
    np.testing.assert_array_equal(saturate(tau, None), tau)
    np.testing.assert_array_equal(saturate(tau, jnp.array([1.0, 10.0])), [1.0, -7.0])
    np.testing.assert_array_equal(saturate(tau, 2.0), [2.0, -2.0])


def test_an_impossible_limit_is_refused():
    from helpers import assert_refused

    base = dict(name="x", n_samples=4, t1=6.0, system={"name": "two_link_planar"}, controller={"name": "fsfb"})
    assert_refused({**base, "actuator": {"torque_limit": -1.0}}, "actuator.torque_limit", ["> 0"])
    assert_refused({**base, "actuator": {"torque_limit": [1.0, 2.0, 3.0]}}, "actuator.torque_limit", ["one per joint"])
    assert_refused({**base, "success": {"attraction": {"ball": 0.1, "settle_time": 7.0}}}, "success.attraction.settle_time",
                   ["< t1"])
    system, traj = clx.systems.TwoLinkPlanar(), clx.trajectories.SinusoidRamp()
    for bad in (0.0, [1.0, 2.0, 3.0]):
        with pytest.raises(ValueError, match="torque_limit"):
            clx.simulate(system, clx.controllers.FSFB(), traj, clx.Stack(times=jnp.linspace(0.5, 5.0, 4)),
                         q0=jnp.zeros(2), theta_hat0=jnp.zeros(5), t1=1.0, torque_limit=bad)


@pytest.mark.slow
def test_a_saturated_run_fails_the_criterion_that_the_unlimited_run_meets():
    system, traj = clx.systems.TwoLinkPlanar(), clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=jnp.linspace(0.5, 5.0, 20))
    ctrl = clx.controllers.FSFB(alpha=2.0, kp=20.0, kr=20.0, gamma=5.0, k_theta=1.0, beta=5.0)
    q0 = jnp.asarray(traj.position(0.0)) - 1.5 * jnp.array([0.6, 0.8])
    run = jax.jit(lambda lim: clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=10.0,
                                           n_save=101, solver="tsit5", torque_limit=lim))
    for limit, want in ((1e9, True), (1.0, False)):
        sol = run(jnp.asarray(limit))
        assert float(jnp.max(jnp.abs(sol.tau))) <= limit
        out = attraction_metrics(sol.ts, jnp.linalg.norm(sol.e, axis=1), sol.status, ball=0.05, settle_time=5.0)
        assert bool(out["attracted"]) is want
