"""User laws and trajectories: the examples run like built-ins, and bad user code is refused.

Compiled programs (t1 = 3 s, 31 saves, 5-point stack): NoCL vmapped over q0; SigmaMod vmapped
over (q0, sigma); SigmaMod single run (built-in and user trajectory: two programs); MemoryCL
vmapped over q0 on a MultiSine. Everything else only traces (``jax.eval_shape``).
"""

import importlib.util
import os
import pathlib
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from clx.experiments._registry import load_user_controller
from clx.simulation._user_check import UserCodeError, check_user_controller, check_user_trajectory
from helpers import AbstractEstimateStateLaw

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
T1, N_SAVE = 3.0, 31
THIS_FILE = os.path.basename(__file__)


def _example(name):
    spec = importlib.util.spec_from_file_location(f"clx_example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


sigma_mod = _example("sigma_mod")
memory_cl = _example("memory_cl")
SYSTEM = clx.systems.TwoLinkPlanar()
TRAJ = clx.trajectories.SinusoidRamp()
STACK = clx.Stack(times=jnp.linspace(0.5, 2.5, 5))
Q0S = jnp.array([[0.1, -0.1], [0.3, 0.2], [-0.2, 0.05]])
SIGMAS = jnp.array([0.0, 0.05, 0.5])
RUN_FIELDS = ("q", "dq", "e", "theta_hat", "tau", "tau_f", "y_norm", "stack_U", "t_end")
RTOL = ATOL = 1e-12  # measured differences ~2e-13 (tau): XLA fuses the two laws' arithmetic differently


def _run(controller, q0, trajectory=TRAJ, **kwargs):
    return clx.simulate(SYSTEM, controller, trajectory, STACK, q0=q0, theta_hat0=jnp.zeros(SYSTEM.p), t1=T1, n_save=N_SAVE, **kwargs)


def _assert_same_runs(a, b, rtol=RTOL, atol=ATOL):
    for name in RUN_FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=rtol, atol=atol, err_msg=name)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.num_steps, b.num_steps)


@pytest.fixture(scope="module")
def sigma_batch():
    """SigmaMod vmapped over (q0, sigma), sigma traced: one program for every sigma."""
    run = jax.jit(jax.vmap(lambda q0, sigma: _run(sigma_mod.SigmaMod(sigma=sigma), q0)))
    return run


@pytest.fixture(scope="module")
def sigma_single():
    return jax.jit(lambda q0, sigma: _run(sigma_mod.SigmaMod(sigma=sigma), q0))


@pytest.mark.slow  # ~30 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_sigma_zero_equals_no_cl_sample_for_sample(sigma_batch):
    no_cl = jax.vmap(lambda q0: _run(clx.controllers.NoCL(), q0))(Q0S)
    user = sigma_batch(Q0S, jnp.zeros(3))
    assert np.all(np.asarray(no_cl.status) == 0)
    _assert_same_runs(no_cl, user)


@pytest.mark.slow  # ~30-40 s: the default run stays under 10 minutes on 2 cores (.ci/run runs it)
def test_sigma_sweep_vmap_equals_single_runs(sigma_batch, sigma_single):
    q0s = jnp.repeat(Q0S[:1], 3, axis=0)
    batch = sigma_batch(q0s, SIGMAS)
    for i, sigma in enumerate(SIGMAS):
        single = sigma_single(q0s[i], sigma)
        _assert_same_runs(jax.tree_util.tree_map(lambda x: x[i], batch), single)
    # The swept gain acts: the leakage pulls the estimate toward zero.
    gap = np.abs(np.asarray(batch.theta_hat[2, -1]) - np.asarray(batch.theta_hat[0, -1]))
    assert np.max(gap) > 1e-2, gap
    assert np.linalg.norm(batch.theta_hat[2, -1]) < np.linalg.norm(batch.theta_hat[0, -1])


class UserSinusoidRamp(clx.trajectories.AbstractTrajectory):
    """A user's copy of SinusoidRamp, written with jnp.sin (the built-in uses a polynomial sine)."""

    amplitude: jax.Array
    frequency: float = 1.0
    ramp: float = 0.3

    def position(self, t):
        return self.amplitude * jnp.sin(self.frequency * t) * (1.0 - jnp.exp(-self.ramp * t**3))


@pytest.mark.slow  # ~18 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_user_trajectory_equal_to_sinusoid_ramp_gives_the_same_run(sigma_single):
    user = check_user_trajectory(UserSinusoidRamp, {"amplitude": [0.7, 1.2]}, SYSTEM)
    for t in (0.0, 0.8, 2.9):
        np.testing.assert_allclose(jnp.stack(user.derivatives(t, 3)), jnp.stack(TRAJ.derivatives(t, 3)), rtol=1e-14, atol=1e-15)
    builtin_run = sigma_single(Q0S[1], 0.05)
    user_run = _run(sigma_mod.SigmaMod(sigma=0.05), Q0S[1], trajectory=user)
    _assert_same_runs(builtin_run, user_run)


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
def test_memory_cl_runs_vmapped_and_its_memory_is_the_weighted_integral():
    traj = clx.trajectories.MultiSine(amplitude=[[0.5, 0.3], [0.6, 0.3]], frequency=[[1.0, 2.3], [1.3, 3.1]])
    law = check_user_controller(memory_cl.MemoryCL, {"forgetting": 0.5}, SYSTEM, traj, sampled=["forgetting"])
    ts = np.linspace(0.0, T1, 301)
    sols = jax.vmap(lambda q0: clx.simulate(SYSTEM, law, traj, STACK, q0=q0, theta_hat0=jnp.zeros(SYSTEM.p), t1=T1, ts=ts))(Q0S[:2])
    assert np.all(np.asarray(sols.status) == 0)
    # Independent route: Y_df on a fine grid (its own solve), trapezoid rule of the definitions.
    fine = np.linspace(0.0, T1, 3001)
    Ydf = np.asarray(clx.filtered_desired_regressor(SYSTEM, traj, law.beta, fine))
    weight = np.exp(-0.5 * (T1 - fine))
    Omega = np.trapezoid(weight[:, None, None] * np.einsum("tnp,tnq->tpq", Ydf, Ydf), fine, axis=0)
    for i in range(2):
        np.testing.assert_allclose(sols.final_state.ctrl.Omega[i], Omega, rtol=1e-5, atol=1e-6 * np.max(np.abs(Omega)))  # trapezoid error ~5e-7
        Y_saved = Ydf[::10]  # the fine grid contains the save times
        omega = np.trapezoid(np.exp(-0.5 * (T1 - ts))[:, None] * np.einsum("tnp,tn->tp", Y_saved, np.asarray(sols.tau_f[i])), ts, axis=0)
        np.testing.assert_allclose(sols.final_state.ctrl.omega[i], omega, rtol=2e-3, atol=1e-3 * np.max(np.abs(omega)))
    assert float(memory_cl.memory_lambda_min(sols)[0]) > 0


# --- refusals -------------------------------------------------------------------------------


class _ProbeBase(clx.controllers.AbstractController):
    """A small full-featured law whose ``defect`` switches one bug on."""

    defect: str = eqx.field(static=True, default="")
    gain: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return jnp.concatenate([state, state]) if self.defect == "theta_shape" else state

    def control(self, t, state, meas, des, filters, cl):
        e = des.qd - meas.q
        tau = des.Yd @ state + self.gain * e
        if self.defect == "reads_dq":
            tau = tau - meas.dq
        if self.defect == "reads_dyd":
            tau = tau + des.dYd @ state
        if self.defect == "tau_shape":
            tau = jnp.concatenate([tau, tau[:1]])
        if self.defect == "not_pair":
            return tau
        if self.defect == "state_structure":
            return tau, (state, state)
        return tau, des.Yd.T @ e

    def record_value(self, meas, des):
        if self.defect == "record_reads_dq":
            return jnp.sum(meas.dq**2)
        if self.defect == "record_reads_dyd":
            return jnp.sum(des.dYd)
        return jnp.zeros((), meas.q.dtype)

    def record(self, state, event):
        if self.defect == "record_reads_accel":
            return clx.stacks.StackEntry(Y=2.0 * event.Y_measured, U=event.tau, rho=jnp.zeros(()))
        if self.defect == "record_shape":
            return clx.stacks.StackEntry(Y=None, U=jnp.zeros(3), rho=jnp.zeros(()))
        if self.defect == "record_type":
            return event.tau
        return super().record(state, event)

    def after_record(self, state, event, recorded):
        return (state, state) if self.defect == "after_record_structure" else state

    def error_vector(self, state, q, dq, des, theta):
        return jnp.concatenate([des.qd - q, theta - state])

    def kappa(self, m1, m2, n, p):
        return jnp.ones(3) if self.defect == "kappa_shape" else jnp.sqrt(m2 / m1)


class FullStateProbe(_ProbeBase):
    uses_velocity: ClassVar[bool] = True


class OutputFeedbackProbe(_ProbeBase):
    uses_velocity: ClassVar[bool] = False


class ConcreteOnlyProbe(_ProbeBase):
    """Its check needs the gain's concrete value: it cannot be sampled."""

    uses_velocity: ClassVar[bool] = True

    def __check_init__(self):
        if float(self.gain) <= 0:
            raise ValueError("gain must be positive")


class NoKappa(AbstractEstimateStateLaw):
    beta: float = 5.0
    k_theta: float = 0.0
    uses_velocity: ClassVar[bool] = True

    def control(self, t, state, meas, des, filters, cl):
        return des.Yd @ state, jnp.zeros_like(state)

    def error_vector(self, state, q, dq, des, theta):
        return theta - state


class NoFields(clx.controllers.AbstractController):
    uses_velocity: ClassVar[bool] = True
    init = theta_hat = control = error_vector = kappa = staticmethod(lambda *a: None)


class NoVelocityFlag(clx.controllers.AbstractController):
    beta: float = 5.0
    k_theta: float = 0.0
    init = theta_hat = control = error_vector = kappa = staticmethod(lambda *a: None)


class NotALaw(eqx.Module):
    gain: float = 1.0


@pytest.mark.parametrize(
    "obj, gains, kwargs, match",
    [
        (NotALaw, {}, {}, r"NotALaw is not a subclass of clx\.controllers\.AbstractController"),
        (lambda **kw: 3.0, {}, {}, r"returned a float, not a clx\.controllers\.AbstractController"),
        ("sigma_mod.py", {}, {}, r"is a str, neither a subclass"),
        (NoKappa, {}, {}, r"does not implement the abstract method\(s\) \['kappa'\]"),
        (NoFields, {}, {}, r"does not define the field\(s\) \['beta', 'k_theta'\]"),
        (NoVelocityFlag, {}, {}, r"must set the class variable uses_velocity"),
        (FullStateProbe, {"gian": 1.0}, {}, r"unknown gain\(s\) \['gian'\]; FullStateProbe accepts \['beta', 'defect', 'gain', 'k_theta'\]"),
        (FullStateProbe(), {"gain": 2.0}, {}, r"gain\(s\) given for an already-built FullStateProbe"),
        (FullStateProbe, {"defect": "tau_shape"}, {}, r"control returns tau of shape \(3,\), expected \(2,\)"),
        (FullStateProbe, {"defect": "not_pair"}, {}, r"control must return a pair \(tau, d state/dt\)"),
        (FullStateProbe, {"defect": "state_structure"}, {}, r"control returns d state/dt .* does not match the state from init"),
        (FullStateProbe, {"defect": "theta_shape"}, {}, r"theta_hat returns shape \(10,\), expected \(5,\)"),
        (FullStateProbe, {"defect": "kappa_shape"}, {}, r"kappa returns shape \(3,\), expected a scalar"),
        (FullStateProbe, {"defect": "reads_dyd"}, {}, r"control reads Desired\.dYd, but the law has needs_regressor_rate = False"),
        (OutputFeedbackProbe, {"defect": "reads_dq"}, {}, r"control reads Measurement\.dq, but the law has uses_velocity = False"),
        (OutputFeedbackProbe, {"defect": "record_reads_dq"}, {}, r"record_value reads Measurement\.dq"),
        (FullStateProbe, {"defect": "record_reads_dyd"}, {}, r"record_value reads Desired\.dYd, which it is never given"),
        (FullStateProbe, {"beta": [5.0, 5.0]}, {}, r"filter_gain\(\) has shape \(2,\); the filters .* need a scalar"),
        (FullStateProbe, {"defect": "record_reads_accel"}, {}, r"record reads RecordEvent\.ddq or Y_measured, but the law has uses_acceleration = False"),
        (FullStateProbe, {"defect": "record_shape"}, {}, r"record returns StackEntry\.U of shape \(3,\), expected \(2,\)"),
        (FullStateProbe, {"defect": "record_type"}, {}, r"record returns ArrayImpl|record returns .*expected clx\.stacks\.StackEntry"),
        (FullStateProbe, {"defect": "after_record_structure"}, {}, r"after_record returns .* does not match the state from init"),
        (ConcreteOnlyProbe, {"gain": 1.0}, {"sampled": ["gain"]}, r"with \['gain'\] traced, as when they are sampled or swept"),
        (FullStateProbe, {"gain": 1.0}, {"sampled": ["kp"]}, r"sampled gain\(s\) \['kp'\] are not among the gains given"),
    ],
)
def test_check_user_controller_refuses(obj, gains, kwargs, match):
    with pytest.raises(UserCodeError, match=match) as info:
        check_user_controller(obj, gains, SYSTEM, TRAJ, **kwargs)
    if not isinstance(obj, str) and getattr(obj, "__name__", "") != "<lambda>":
        assert THIS_FILE in info.value.source, info.value.source


def test_check_user_controller_refuses_bad_gain_values_with_the_laws_own_message():
    with pytest.raises(UserCodeError, match=r"sigma_mod\.py:SigmaMod: building it with gain\(s\) \{sigma: -1.0\} failed: "
                       r"ValueError: SigmaMod\.sigma must be finite and >= 0"):
        check_user_controller(sigma_mod.SigmaMod, {"sigma": -1.0}, SYSTEM, TRAJ)
    with pytest.raises(UserCodeError, match=r"check_dims\(n=2, p=5\) refuses the gains: ValueError: SigmaMod\.kp has shape \(3,\)"):
        check_user_controller(sigma_mod.SigmaMod, {"kp": [20.0, 20.0, 20.0]}, SYSTEM, TRAJ)


def test_without_the_defect_the_probes_pass():
    # The refusals above come from the defects, not from the probe itself.
    for cls in (FullStateProbe, OutputFeedbackProbe, ConcreteOnlyProbe):
        assert isinstance(check_user_controller(cls, {"gain": 2.0}, SYSTEM, TRAJ), cls)
    law = check_user_controller(FullStateProbe, {"gain": 2.0}, SYSTEM, TRAJ, sampled=["gain"])
    assert float(law.gain) == 2.0


@pytest.mark.parametrize(
    "obj, gains",
    [
        (sigma_mod.SigmaMod, {"sigma": 0.1, "gamma": [5.0] * 5}),
        (memory_cl.MemoryCL, {"k_theta": 2.0}),
        (clx.controllers.FSFB, {"kp": 10.0}),
        (clx.controllers.NoCL, {}),
        (clx.controllers.OFBGradient, {"k_theta": 0.5}),
        (clx.controllers.OFBComposite, {}),
        (clx.controllers.ICL, {}),  # needs_model: given model=system
        (clx.controllers.SlotineLi, {"kd": 10.0}),
        (lambda sigma: sigma_mod.SigmaMod(sigma=sigma, kp=30.0), {"sigma": 0.2}),  # a factory
        (sigma_mod.SigmaMod(sigma=0.3), {}),  # an instance
    ],
)
def test_check_user_controller_accepts_user_and_builtin_laws(obj, gains):
    law = check_user_controller(obj, gains, SYSTEM, TRAJ, sampled=[k for k in gains if k != "gamma"])
    assert isinstance(law, clx.controllers.AbstractController)
    for name, value in gains.items():
        np.testing.assert_array_equal(getattr(law, name), value)


def test_load_user_controller_names_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"does not exist"):
        load_user_controller(tmp_path / "missing.py", "Law", {}, SYSTEM, TRAJ)
    path = tmp_path / "bad_law.py"
    path.write_text("class Law:\n    pass\n")
    with pytest.raises(ValueError, match=r"defines no 'MyLaw'; it defines \['Law'\]"):
        load_user_controller(path, "MyLaw", {}, SYSTEM, TRAJ)
    with pytest.raises(UserCodeError, match=rf"^{path}:Law: Law is not a subclass of clx\.controllers\.AbstractController"):
        load_user_controller(path, "Law", {}, SYSTEM, TRAJ)
    broken = tmp_path / "broken.py"
    broken.write_text("import clx\nclass Law(clx.controllers.AbstractController:\n")
    with pytest.raises(UserCodeError, match=rf"^{broken}: importing it failed: SyntaxError"):
        load_user_controller(broken, "Law", {}, SYSTEM, TRAJ)
    law = load_user_controller(EXAMPLES / "sigma_mod.py", "SigmaMod", {"sigma": 0.1}, SYSTEM, TRAJ)
    assert type(law).__name__ == "SigmaMod"


class WrongShapeTrajectory(clx.trajectories.AbstractTrajectory):
    extra: int = 1

    def position(self, t):
        return jnp.zeros(2 + self.extra) + t


class NumpyTrajectory(clx.trajectories.AbstractTrajectory):
    def position(self, t):
        return np.array([np.sin(float(t)), 0.0])


class NoPosition(clx.trajectories.AbstractTrajectory):
    pass


class ConcreteAmplitude(clx.trajectories.AbstractTrajectory):
    amplitude: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)

    def __check_init__(self):
        if float(self.amplitude) < 0:
            raise ValueError("amplitude must be >= 0")

    def position(self, t):
        return self.amplitude * jnp.sin(t) * jnp.ones(2)


@pytest.mark.parametrize(
    "obj, params, kwargs, match",
    [
        (NotALaw, {}, {}, r"NotALaw is not a subclass of clx\.trajectories\.AbstractTrajectory"),
        (lambda: jnp.zeros(2), {}, {}, r"returned a .*Array.*, not a clx\.trajectories\.AbstractTrajectory"),
        (NoPosition, {}, {}, r"does not implement the abstract method\(s\) \['position'\]"),
        (WrongShapeTrajectory, {}, {}, r"position\(t\) returns shape \(3,\), expected \(2,\)"),
        (WrongShapeTrajectory, {"extr": 2}, {}, r"unknown parameter\(s\) \['extr'\]; WrongShapeTrajectory accepts \['extra'\]"),
        (NumpyTrajectory, {}, {}, r"position fails on inputs of the plant's shapes: ConcretizationTypeError"),
        (ConcreteAmplitude, {"amplitude": 1.0}, {"sampled": ["amplitude"]}, r"with \['amplitude'\] traced"),
        (clx.trajectories.MultiSine, {"amplitude": [[0.1], [0.2], [0.3]], "frequency": 1.0}, {},
         r"position\(t\) returns shape \(3,\), expected \(2,\)"),
        (clx.trajectories.MultiSine, {"amplitude": [0.1, 0.2], "frequency": 1.0}, {}, r"amplitude must be an \(n, K\) array"),
    ],
)
def test_check_user_trajectory_refuses(obj, params, kwargs, match):
    with pytest.raises(UserCodeError, match=match):
        check_user_trajectory(obj, params, SYSTEM, **kwargs)


def test_check_user_trajectory_accepts():
    multi = check_user_trajectory(
        clx.trajectories.MultiSine, {"amplitude": [[0.5, 0.1], [0.4, 0.2]], "frequency": [1.0, 2.5], "phase": 0.3},
        SYSTEM, sampled=["amplitude", "phase"],
    )
    assert multi.phase.shape == (2, 2)
    assert isinstance(check_user_trajectory(ConcreteAmplitude, {"amplitude": 0.5}, SYSTEM), ConcreteAmplitude)
    assert isinstance(check_user_trajectory(WrongShapeTrajectory, {"extra": 0}, SYSTEM), WrongShapeTrajectory)
    assert check_user_trajectory(TRAJ, {}, SYSTEM) is TRAJ


class LeakyGradientCL(AbstractEstimateStateLaw):
    """A law whose own ``beta`` is a leakage gain, ``th' = gamma (Y_d^T r + k_theta cl(th)) - beta th``;
    clx's filters run on ``filter_beta`` (``filter_gain``), so the two never share a name."""

    alpha: jax.Array = eqx.field(converter=jnp.asarray, default=2.0)
    kp: jax.Array = eqx.field(converter=jnp.asarray, default=20.0)
    kr: jax.Array = eqx.field(converter=jnp.asarray, default=20.0)
    gamma: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    beta: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    filter_beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)

    uses_velocity: ClassVar[bool] = True

    def filter_gain(self):
        return self.filter_beta

    def control(self, t, state, meas, des, filters, cl):
        e = des.qd - meas.q
        r = des.dqd - meas.dq + self.alpha * e
        tau = des.Yd @ state + self.kp * e + self.kr * r
        return tau, self.gamma * (des.Yd.T @ r + self.k_theta * cl(state)) - self.beta * state

    def error_vector(self, state, q, dq, des, theta):
        return jnp.concatenate([des.qd - q, theta - state])

    def kappa(self, m1, m2, n, p):
        return jnp.ones(())


def test_a_laws_own_beta_is_apart_from_the_filter_gain():
    """Without leakage the law is FSFB (kn1 = kn2 = 0) whose filter gain is ``filter_beta``: the
    same run, filters and stack included; FSFB at the default beta is another run."""
    law = check_user_controller(LeakyGradientCL, {"beta": 0.0, "filter_beta": 7.0}, SYSTEM, TRAJ)
    kw = dict(q0=jnp.array([0.2, -0.1]), theta_hat0=jnp.zeros(5), t1=T1, n_save=N_SAVE, solver="tsit5")
    own = clx.simulate(SYSTEM, law, TRAJ, STACK, **kw)
    fsfb = clx.simulate(SYSTEM, clx.controllers.FSFB(beta=7.0), TRAJ, STACK, **kw)
    for name in ("q", "theta_hat", "tau_f", "stack_Y", "stack_U"):
        np.testing.assert_allclose(getattr(own, name), getattr(fsfb, name), rtol=1e-9, atol=1e-11, err_msg=name)
    other = clx.simulate(SYSTEM, clx.controllers.FSFB(beta=5.0), TRAJ, STACK, **kw)
    assert np.max(np.abs(np.asarray(other.tau_f) - np.asarray(own.tau_f))) > 1e-3
