import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import pytest

import clx
from helpers import default_setup

N, P = 2, 5
LEVELS = dict(noise_rms=1e-3, noise_cutoff=30.0, disturbance_max=0.5, disturbance_cutoff=5.0, coulomb=0.2,
              coulomb_eps=0.05, drift=0.05, drift_omega=0.3)


def make(key, **levels):
    return clx.Perturbation.from_key(key, clx.PerturbationLevels(**levels), N, P)


def signals(pert, ts):
    return jax.vmap(lambda t: jnp.concatenate([pert.noise(t), pert.noise_rate(t), pert.disturbance(t),
                                               pert.theta(jnp.arange(1.0, P + 1), t)]))(ts)


def test_reproducible_per_key_and_independent_of_the_batch():
    keys = jax.vmap(lambda j: jax.random.fold_in(jax.random.PRNGKey(7), j))(jnp.arange(6))
    noise_rms = jnp.linspace(0.0, 2e-3, 6)
    ts = jnp.linspace(0.0, 10.0, 101)
    batched = jax.vmap(lambda k, s: signals(clx.Perturbation.from_key(k, dict(LEVELS, noise_rms=s), N, P), ts))(keys, noise_rms)
    batched_fields = jax.vmap(lambda k, s: clx.Perturbation.from_key(k, dict(LEVELS, noise_rms=s), N, P))(keys, noise_rms)
    for j in (0, 3, 5):  # a chunk of one, and one at another position of the batch
        fields = clx.Perturbation.from_key(keys[j], dict(LEVELS, noise_rms=noise_rms[j]), N, P)
        for a, b in zip(jtu.tree_leaves(batched_fields), jtu.tree_leaves(fields)):
            np.testing.assert_array_equal(a[j], b)
        single = signals(clx.Perturbation.from_key(keys[j], dict(LEVELS, noise_rms=noise_rms[j]), N, P), ts)
        np.testing.assert_array_equal(batched[j], single)
    again = signals(make(keys[3], **dict(LEVELS, noise_rms=float(noise_rms[3]))), ts)
    np.testing.assert_array_equal(batched[3], again)
    other = signals(make(keys[4], **LEVELS), ts)
    assert not np.allclose(other, again)


def test_levels_scale_a_fixed_waveform():
    key = jax.random.PRNGKey(3)
    a, b = make(key, noise_rms=1e-3, disturbance_max=0.2), make(key, noise_rms=3e-3, disturbance_max=0.6)
    ts = jnp.linspace(0.0, 5.0, 51)
    np.testing.assert_allclose(jax.vmap(b.noise)(ts), 3 * jax.vmap(a.noise)(ts), rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(jax.vmap(b.disturbance)(ts), 3 * jax.vmap(a.disturbance)(ts), rtol=1e-12, atol=1e-18)


def test_noise_is_band_limited_by_fft():
    cutoff = 30.0  # rad/s
    dt, T = 0.01, 400.0  # Nyquist 314 rad/s, resolution 2 pi / T = 0.016 rad/s
    ts = jnp.arange(0.0, T, dt)
    window = np.hanning(ts.shape[0])

    def power_above(pert, omega_limit):
        x = np.asarray(jax.vmap(pert.noise)(ts))[:, 0]
        spec = np.abs(np.fft.rfft(x * window)) ** 2
        omega = 2 * np.pi * np.fft.rfftfreq(x.size, dt)
        return spec[omega > omega_limit].sum() / spec.sum()

    key = jax.random.PRNGKey(11)
    assert power_above(make(key, noise_rms=1e-3, noise_cutoff=cutoff), 1.05 * cutoff) < 1e-8
    # the check can fail: the same waveform at twice the cutoff puts its power above the first one
    assert power_above(make(key, noise_rms=1e-3, noise_cutoff=2 * cutoff), 1.05 * cutoff) > 0.1
    pert = make(key, noise_rms=1e-3, noise_cutoff=cutoff)
    assert float(jnp.max(pert.noise_omega)) < cutoff and float(jnp.min(pert.noise_omega)) >= 0


def test_noise_rms_and_disturbance_bound():
    keys = jax.random.split(jax.random.PRNGKey(5), 4000)
    sigma = 2e-3
    at_t = jax.vmap(lambda k: make(k, noise_rms=sigma).noise(1.7))(keys)  # (4000, n)
    rms = np.sqrt(np.mean(np.asarray(at_t) ** 2, axis=0))
    np.testing.assert_allclose(rms, sigma, rtol=0.05)  # ensemble RMS over random phases
    d_max = 0.5
    pert = make(jax.random.PRNGKey(9), disturbance_max=d_max, disturbance_cutoff=5.0)
    d = np.asarray(jax.vmap(pert.disturbance)(jnp.linspace(0.0, 200.0, 20001)))
    assert np.all(np.abs(d) <= d_max * (1 + 1e-12)) and np.abs(d).max() > 0.4 * d_max


def test_noise_rate_is_the_derivative_of_the_noise():
    pert = make(jax.random.PRNGKey(2), noise_rms=1e-3)
    for t in (0.0, 0.37, 4.2):
        t = jnp.asarray(t)
        _, by_jvp = jax.jvp(pert.noise, (t,), (jnp.ones_like(t),))
        np.testing.assert_allclose(pert.noise_rate(t), by_jvp, rtol=1e-12, atol=1e-16)


def test_friction_and_drift_formulas():
    pert = make(jax.random.PRNGKey(4), coulomb=0.3, coulomb_eps=0.1, drift=0.05, drift_omega=0.2)
    dq = jnp.array([0.05, -2.0])
    np.testing.assert_allclose(pert.friction(dq), 0.3 * np.tanh(np.asarray(dq) / 0.1), rtol=1e-14)
    theta = jnp.array([3.473, 0.196, 0.242, 5.3, 1.1])
    phase = np.asarray(pert.drift_phase)
    np.testing.assert_allclose(pert.theta(theta, 7.0), np.asarray(theta) * (1 + 0.05 * np.sin(0.2 * 7.0 + phase)), rtol=1e-14)
    zero = make(jax.random.PRNGKey(4))
    np.testing.assert_array_equal(zero.theta(theta, 7.0), theta)
    np.testing.assert_array_equal(zero.noise(3.0), jnp.zeros(N))
    np.testing.assert_array_equal(zero.disturbance(3.0) - zero.friction(dq), jnp.zeros(N))


def test_bad_levels_are_rejected_with_the_key_named():
    with pytest.raises(ValueError, match="unknown level.*noise_level.*allowed"):
        clx.PerturbationLevels.from_mapping(dict(noise_level=1.0))
    with pytest.raises(ValueError, match="noise_rms must be >= 0"):
        clx.PerturbationLevels(noise_rms=-1.0)
    with pytest.raises(ValueError, match="coulomb_eps must be > 0"):
        clx.PerturbationLevels(coulomb_eps=0.0)
    with pytest.raises(ValueError, match="drift must be < 1"):
        clx.PerturbationLevels(drift=1.5)


def test_vector_field_hook_against_a_hand_built_one():
    """The perturbed closed loop = the controller fed q + n, dq + n' and a plant with theta(t),
    torque tau + d - F_c tanh(dq / eps), composed here by hand."""
    system, traj, stack = default_setup()
    ctrl = clx.controllers.FSFB()
    cl = clx.CLTerm.from_memory(clx.StackMemory.empty(clx.stack_regressors(system, traj, stack, ctrl.beta)))
    pert = make(jax.random.PRNGKey(1), **LEVELS)
    t = 1.3
    s = clx.ClosedLoopState(q=jnp.array([0.2, -0.1]), dq=jnp.array([0.3, 0.4]), tau_f=jnp.array([1.0, 2.0]),
                            Y_df=jnp.ones((N, P)), ctrl=jnp.arange(P, dtype=float))
    ds, tau, _ = clx.closed_loop(t, s, (system, ctrl, traj, cl), pert)

    des = clx.desired(system, traj, t, False)
    meas = clx.controllers.Measurement(q=s.q + pert.noise(t), dq=s.dq + pert.noise_rate(t))
    tau_ref, dctrl_ref = ctrl.control(t, s.ctrl, meas, des, clx.controllers.Filters(s.tau_f, s.Y_df), cl)
    plant = clx.systems.TwoLinkPlanar(theta=pert.theta(system.theta, t))
    ddq_ref = jnp.linalg.solve(plant.M(s.q), tau_ref + pert.disturbance(t) - 0.2 * jnp.tanh(s.dq / 0.05)
                               - plant.C(s.q, s.dq) @ s.dq - plant.F(s.dq))
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-13)
    np.testing.assert_allclose(ds.ctrl, dctrl_ref, rtol=1e-13)
    np.testing.assert_allclose(ds.dq, ddq_ref, rtol=1e-10)
    np.testing.assert_allclose(ds.tau_f, ctrl.beta * (tau_ref - s.tau_f), rtol=1e-13)  # the filter sees the commanded torque
    # and it differs from the unperturbed field
    ds0, _, _ = clx.closed_loop(t, s, (system, ctrl, traj, cl))
    assert not np.allclose(ds0.dq, ds.dq)


@pytest.fixture(scope="module")
def runs():
    system, traj, stack = default_setup()
    ctrl = clx.controllers.FSFB()
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(P), t1=2.0, n_save=21)
    key = jax.random.PRNGKey(0)
    exact = clx.simulate(system, ctrl, traj, stack, **kw)
    zero = clx.simulate(system, ctrl, traj, stack, perturbation=make(key), **kw)
    disturbed = clx.simulate(system, ctrl, traj, stack, perturbation=make(key, disturbance_max=0.5), **kw)
    return exact, zero, disturbed


def test_zero_levels_are_bit_identical_to_the_exact_path(runs):
    exact, zero, _ = runs
    for path, a, b in zip(jtu.tree_leaves_with_path(exact), jtu.tree_leaves(exact), jtu.tree_leaves(zero)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jtu.keystr(path[0]))
    assert len(jtu.tree_leaves(exact)) == len(jtu.tree_leaves(zero)) > 10


def test_a_disturbance_changes_the_run(runs):
    exact, _, disturbed = runs
    assert int(disturbed.status) == 0
    gap = float(jnp.max(jnp.abs(disturbed.e - exact.e)))
    assert 1e-6 < gap < 0.1  # visible, and bounded for a 0.5 N m disturbance over 2 s
