"""Lock-step batches (``clx.simulate(..., lockstep=True)`` under ``jax.vmap``): every run of the
batch takes the batch's steps. Checked against the default mode (each run its own steps) as the
independent route: a tight-tolerance reference, the tolerance met, failures flagged run by run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from helpers import default_setup

Q0S = jnp.array([[0.3, -0.3], [-0.45, 0.2], [0.1, 0.4], [0.0, -0.1]])
THETAS = jnp.array([[3.473, 0.196, 0.242, 5.3, 1.1], [3.0, 0.22, 0.2, 4.5, 1.3],
                    [3.9, 0.17, 0.28, 6.0, 0.9], [3.473, 0.196, 0.242, 5.3, 1.1]])


def batch(*, lockstep, solver=None, t1=4.0, n_save=9, **kw):
    """FSFB runs from ``Q0S`` on the plants ``THETAS``, one ``jax.vmap``."""
    _, traj, stack = default_setup()
    ctrl = clx.controllers.FSFB()

    def run(q0, theta):
        return clx.simulate(clx.systems.TwoLinkPlanar(theta=theta), ctrl, traj, stack, q0=q0,
                            theta_hat0=jnp.zeros(5), t1=t1, n_save=n_save, solver=solver, lockstep=lockstep, **kw)

    return jax.jit(jax.vmap(run))(Q0S, THETAS)


def final_state(sol):
    return np.concatenate([np.asarray(sol.q[:, -1]), np.asarray(sol.dq[:, -1]), np.asarray(sol.theta_hat[:, -1])], 1)


@pytest.fixture(scope="module")
def reference():
    """The batch's final states in the default mode at a tight tolerance (one compile for the module)."""
    return final_state(batch(lockstep=False, rtol=1e-11, atol=1e-13))


# behind slow: two compiles each and the module's reference (the default run's time)
@pytest.mark.parametrize("solver", [pytest.param(s, marks=pytest.mark.slow) for s in ("kencarp5", "tsit5", "rodas5p")])
def test_lockstep_batch_meets_the_tolerance_of_its_own_runs(solver, reference):
    own = batch(lockstep=False, solver=solver)
    lock = batch(lockstep=True, solver=solver)
    assert np.all(np.asarray(lock.status) == 0)
    # one step sequence for the batch: the step count is the batch's
    assert len(set(np.asarray(lock.num_steps).tolist())) == 1
    own_error = np.abs(final_state(own) - reference).max(axis=1)
    lock_error = np.abs(final_state(lock) - reference).max(axis=1)
    # The batch's step is set by its largest error ratio, so each run's step is at most the one it
    # would take alone and no run is less accurate than its own run at the same tolerance
    # (measured: 0.28-0.63 of it with KenCarp5, 0.11-0.44 Tsit5, 0.42-0.84 Rodas5p; a batch norm
    # that averages the runs instead, KenCarp5: 0.64-2.0).
    assert np.all(lock_error <= own_error), (lock_error, own_error)
    # and the runs are the batch's own runs, not copies of one
    assert np.abs(final_state(lock)[0] - final_state(lock)[1]).max() > 1e-3


@pytest.mark.slow  # two more compiles
def test_lockstep_at_tight_tolerance_agrees_with_the_default_mode(reference):
    for solver in ("kencarp5", "tsit5"):
        tight = batch(lockstep=True, solver=solver, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(final_state(tight), reference, rtol=0, atol=1e-7)


@pytest.mark.slow  # two more compiles: the default run stays under 10 minutes on 2 cores
def test_unbatched_lockstep_run_is_the_default_run():
    system, traj, stack = default_setup()
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=1.0, n_save=3, solver="tsit5")
    a = clx.simulate(system, clx.controllers.FSFB(), traj, stack, lockstep=True, **kw)
    b = clx.simulate(system, clx.controllers.FSFB(), traj, stack, **kw)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_failed_runs_are_flagged_alone_and_spare_the_batch():
    """One batch with a run that diverges (its initial error, against a bound of 20) in the first
    segment and one that runs out of steps later (a CL gain of 1e6, stiff once the stack records).
    A segment in which the batch runs out of steps is solved again run by run, so the statuses are
    the default mode's. The diverging run's damping gain would cost Tsit5 many more steps after it
    diverged, had its error kept a say in the batch's step."""
    _, traj, stack = default_setup()
    q0s = jnp.array([[0.3, -0.3], [1.5, -1.5], [0.1, 0.2], [-0.2, 0.1]])
    krs = jnp.array([20.0, 400.0, 20.0, 20.0])
    k_thetas = jnp.array([1.0, 1.0, 1e6, 1.0])

    def run(q0, kr, k_theta, lockstep):
        ctrl = clx.controllers.FSFB(kr=kr, k_theta=k_theta)
        return clx.simulate(clx.systems.TwoLinkPlanar(), ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=2.0,
                            n_save=3, max_steps=3000, divergence_bound=20.0, solver="tsit5", lockstep=lockstep)

    own = jax.vmap(lambda *a: run(*a, False))(q0s, krs, k_thetas)
    lock = jax.vmap(lambda *a: run(*a, True))(q0s, krs, k_thetas)
    assert [clx.STATUS_NAMES[int(s)] for s in own.status] == ["ok", "diverged", "max_steps", "ok"]
    assert float(own.t_end[1]) < 0.5 < float(own.t_end[2])  # first segment [0, 0.5]; then the stack records
    np.testing.assert_array_equal(np.asarray(lock.status), np.asarray(own.status))
    # it diverged where its own run did, to within a step of either ...
    assert abs(float(lock.t_end[1]) - float(own.t_end[1])) < 0.02
    assert bool(jnp.all(jnp.isnan(lock.q[1][lock.ts[1] > lock.t_end[1]])))
    # ... and the others stayed accurate: the failed runs' errors no longer set their step
    for i in (0, 3):
        np.testing.assert_allclose(lock.theta_hat[i], own.theta_hat[i], rtol=0, atol=1e-5)
    assert int(lock.num_steps[0]) < 1.5 * int(own.num_steps[0]), (lock.num_steps, own.num_steps)


@pytest.mark.slow  # two gradient compiles
def test_gradient_through_a_lockstep_batch_is_the_default_modes():
    _, traj, stack = default_setup()

    def loss(kp, lockstep):
        run = lambda q0: clx.simulate(clx.systems.TwoLinkPlanar(), clx.controllers.FSFB(kp=kp), traj, stack, q0=q0,
                                      theta_hat0=jnp.zeros(5), t1=3.0, n_save=3, rtol=1e-10, atol=1e-12,
                                      solver="tsit5", lockstep=lockstep)
        return jnp.sum(jax.vmap(run)(Q0S[:2]).e[:, -1] ** 2)

    g = float(jax.grad(lambda k: loss(k, True))(20.0))
    h = 1e-3
    fd = float((loss(20.0 + h, False) - loss(20.0 - h, False)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-5)
    assert g == pytest.approx(float(jax.grad(lambda k: loss(k, False))(20.0)), rel=1e-8)
