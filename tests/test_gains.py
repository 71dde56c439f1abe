"""The gain conditions (clx.controllers._conditions, their one home) against an independent computation from
the paper's formulas (SPEC section 4; (kn01)-(kn04), (gradGains0)/(gradGains), (compGains0)/
(compGains)), with the stack constants from a scipy solution of the regressor filter."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from helpers import default_setup
from scipy.integrate import solve_ivp

import clx
from clx.controllers._conditions import run_facts

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


def independent_stack_constants(system, trajectory, beta, times):
    """``lambda_min(sum Y_i^T Y_i)`` and ``lambda_d = max |Y_i|`` with ``Y_df' = beta (Y_d - Y_df)``
    integrated by scipy (DOP853) instead of the library's diffrax filter."""
    n, p = system.n, system.p
    regressor = jax.jit(lambda t: system.regressor(*trajectory.derivatives(t, 2)).reshape(-1))
    sol = solve_ivp(lambda t, y: beta * (np.asarray(regressor(t)) - y), (0.0, float(times[-1])), np.zeros(n * p),
                    method="DOP853", t_eval=np.asarray(times, float), rtol=1e-11, atol=1e-13)
    Y = sol.y.T.reshape(-1, n, p)
    info = np.einsum("inp,inq->pq", Y, Y)
    return float(np.linalg.eigvalsh(info)[0]), float(max(np.linalg.norm(Yi, 2) for Yi in Y))


@pytest.fixture(scope="module")
def setup():
    system, traj, stack = default_setup()
    lam, lam_d = independent_stack_constants(system, traj, 5.0, np.asarray(stack.times))
    return system, traj, stack, lam, lam_d


def _by_name(facts):
    return {c["name"]: c for c in facts["conditions"]}


def test_thm1_conditions_against_the_paper(setup):
    system, traj, stack, lam, lam_d = setup
    ctrl = clx.controllers.FSFB(alpha=3.0, kp=jnp.array([10.0, 30.0]), kr=25.0, k_theta=0.7, kn1=0.01, kn2=1.0)
    facts = run_facts(system, ctrl, traj, stack, t1=40.0, m1=[0.2], m2=[4.0])
    assert facts["lambda_min"] == pytest.approx(lam, rel=1e-6) and facts["lambda_d"] == pytest.approx(lam_d, rel=1e-6)
    c = _by_name(facts)
    # (kn01) k_n1 >> 1/(4 min(alpha lambda_min(K_p), lambda_min(K_r))): min(3 * 10, 25) = 25
    assert c["kn01"]["bound"] == pytest.approx(1 / (4 * 25.0), rel=1e-12)
    assert c["kn01"]["value"] == 0.01 and c["kn01"]["satisfied"] is False  # 0.01 < 0.01
    # (kn02) k_n2 >> 1/(4 k_theta lambda_)
    assert c["kn02"]["bound"] == pytest.approx(1 / (4 * 0.7 * lam), rel=1e-6)
    assert c["kn02"]["satisfied"] is bool(1.0 > 1 / (4 * 0.7 * lam)) and facts["conditions_satisfied"] is False
    assert facts["m1"] == 0.2 and facts["stack_times"] == pytest.approx(np.asarray(stack.times).tolist())


@pytest.mark.parametrize("composite", [False, True])
def test_ofb_conditions_against_the_paper(setup, composite):
    system, traj, stack, lam, lam_d = setup
    cls = clx.controllers.OFBComposite if composite else clx.controllers.OFBGradient
    ctrl = cls(k=50.0, ks=3.0, alpha1=2.0, alpha2=1.5, alpha3=0.8, k_theta=0.5)
    q0 = np.array([[0.3, -0.1], [-0.2, 0.4], [0.0, 0.1]])
    m1 = 0.15
    facts = run_facts(system, ctrl, traj, stack, t1=40.0, q0=q0, m1=[m1, 0.3], m2=[3.0, 4.0])
    # |z(0)| with z = (e, e_f, eta), e_f(0) = 0, eta(0) = alpha1 e(0); q_d(0) = 0 for the default trajectory
    e0 = np.max(np.linalg.norm(q0, axis=1))
    z = e0 * np.sqrt(1 + 2.0**2)
    rho = 1 + z  # rho3 = rho4 = 1 + |z|
    kn2, kn3, kn4 = 1 / (4 * 0.5 * lam), 1 / (4 * 0.8), 0.5  # (kn02), (kn03), (kn04) at their bounds
    cl = kn2 * (0.5 * rho * stack.size * lam_d) ** 2
    extra = kn4 * rho**2 if composite else 0.0
    k_need = (1.5 + cl + kn3 * rho**2 + extra) / (m1 * 1.5)  # (gradGains0) / (compGains0)
    ks_need = 1 + cl + extra  # (gradGains) / (compGains)
    c = _by_name(facts)
    k_name, ks_name = ("compGains0", "compGains") if composite else ("gradGains0", "gradGains")
    assert facts["z_bound"] == pytest.approx(z, rel=1e-12) and facts["m1"] == m1 and facts["m2"] == 4.0
    assert c[k_name]["bound"] == pytest.approx(k_need, rel=1e-6)
    assert c[ks_name]["bound"] == pytest.approx(ks_need, rel=1e-6)
    assert c[k_name]["satisfied"] is bool(50.0 >= k_need) and c[ks_name]["satisfied"] is bool(3.0 >= ks_need)


def test_baselines_have_no_conditions(setup):
    system, traj, stack, _, _ = setup
    facts = run_facts(system, clx.controllers.NoCL(), traj, stack, t1=3.0, m1=[0.2], m2=[4.0])
    assert facts["conditions"] == [] and facts["conditions_satisfied"] is None and facts["theorem"] is None
    assert max(facts["stack_times"]) <= 3.0 and len(facts["stack_times"]) < stack.size  # only instants recorded by t1


def test_shipped_in_hypothesis_config_satisfies_kn01_kn02(setup):
    """configs/exp_thm1_conditions.yaml puts k_n1, k_n2 at 10x the bounds of (kn01)/(kn02) (its comment)."""
    system, traj, stack, lam, _ = setup
    raw = yaml.safe_load((CONFIGS / "exp_thm1_conditions.yaml").read_text())
    assert raw["system"]["name"] == "two_link_planar" and raw["trajectory"]["name"] == "sinusoid_ramp"
    assert raw["stack"]["times"] == {"linspace": [0.5, 5.0, 20]}  # default_setup's stack
    g = raw["controller"]["gains"]
    assert g["beta"] == 5.0
    facts = run_facts(system, clx.controllers.FSFB(**g), traj, stack, t1=raw["t1"], m1=[0.2], m2=[4.0])
    c = _by_name(facts)
    assert c["kn01"]["bound"] == pytest.approx(1 / (4 * min(g["alpha"] * g["kp"], g["kr"])), rel=1e-12)
    assert c["kn02"]["bound"] == pytest.approx(1 / (4 * g["k_theta"] * lam), rel=1e-6)
    assert g["kn1"] == pytest.approx(10 * c["kn01"]["bound"], rel=1e-3)
    assert g["kn2"] == pytest.approx(10 * c["kn02"]["bound"], rel=1e-3)
    assert facts["conditions_satisfied"] is True


def test_margin_defaults_are_the_papers_lower_bounds(setup):
    """``from_gain_conditions`` with its default damping (10x the bounds) equals passing 10x the
    independently computed (kn02)/(kn03)/(kn04) bounds explicitly."""
    system, traj, stack, lam, _ = setup
    kw = dict(rho3_bar=0.05, rho4=(0.5, 0.2), z_bound=1.0, alpha1=2.0, alpha2=1.0, alpha3=0.5, k_theta=0.8)
    for cls, extra in ((clx.controllers.OFBGradient, {}), (clx.controllers.OFBComposite, dict(rho3=0.3))):
        default = clx.controllers.from_gain_conditions(cls, system, traj, stack, **kw, **extra)
        explicit = clx.controllers.from_gain_conditions(
            cls, system, traj, stack, kn2=10 / (4 * 0.8 * lam), kn3=10 / (4 * 0.5),
            kn4=10 * 0.5 if extra else None, **kw, **extra)
        assert float(default.k) == pytest.approx(float(explicit.k), rel=1e-6)
        assert float(default.ks) == pytest.approx(float(explicit.ks), rel=1e-6)
    lows = clx.controllers.damping_lower_bounds(k_theta=0.8, lambda_min=lam, alphas=[2.0, 1.0, 0.5])
    assert lows == pytest.approx(dict(kn2=1 / (4 * 0.8 * lam), kn3=0.5, kn4=0.5), rel=1e-12)


def test_theorem2_gains_from_conditions(setup):
    system, traj, stack, lam, lam_d = setup
    ctrl = clx.controllers.from_gain_conditions(clx.controllers.OFBGradient, system, traj, stack,
                                                rho3_bar=0.05, rho4=(0.5, 0.2), z_bound=1.0, alpha2=1.0)
    m1, _ = clx.systems.inertia_bounds(system)
    kn2 = 10 / (4 * float(ctrl.k_theta) * lam)
    kn3 = 10 / (4 * 1.0)
    cl = kn2 * (float(ctrl.k_theta) * 0.05 * stack.size * lam_d) ** 2
    # (gradGains0): alpha2 k m1 covers alpha2 + the two damping terms; (gradGains) at its bound
    assert float(ctrl.alpha2) * float(ctrl.k) * m1 == pytest.approx(1.0 + cl + kn3 * 0.7**2, rel=1e-6)
    assert float(ctrl.ks) == pytest.approx(1 + cl, rel=1e-6)


def test_theorem3_adds_the_kn4_term():
    system, traj, stack = default_setup()
    kw = dict(rho3_bar=0.05, rho4=0.5)
    g = clx.controllers.from_gain_conditions(clx.controllers.OFBGradient, system, traj, stack, **kw)
    c = clx.controllers.from_gain_conditions(clx.controllers.OFBComposite, system, traj, stack, rho3=0.3, **kw)
    assert float(c.ks) - float(g.ks) == pytest.approx(10 * 0.5 * 0.3**2, rel=1e-12)
    m1, _ = clx.systems.inertia_bounds(system)
    assert (float(c.k) - float(g.k)) * m1 * 1.0 == pytest.approx(10 * 0.5 * 0.3**2, rel=1e-12)


def test_conditions_reject_bad_input():
    system, traj, stack = default_setup()
    with pytest.raises(ValueError, match="computed"):
        clx.controllers.from_gain_conditions(clx.controllers.OFBGradient, system, traj, stack, rho3_bar=0.1,
                                             rho4=0.1, k=3.0)
    with pytest.raises(ValueError, match="z_bound"):
        clx.controllers.ofb_gains(m1=0.1, alpha2=1.0, k_theta=1.0, stack_size=20, lambda_d=1.0, rho3_bar=(1.0, 1.0),
                                  rho4=1.0, kn2=1.0, kn3=1.0)
    with pytest.raises(ValueError, match="lambda_min"):
        clx.controllers.damping_lower_bounds(k_theta=1.0, lambda_min=0.0, alphas=[1.0])


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_gains_from_conditions_run():
    system, traj, stack = default_setup()
    ctrl = clx.controllers.from_gain_conditions(clx.controllers.OFBGradient, system, traj, stack,
                                                rho3_bar=0.01, rho4=0.2, margin=2.0)
    sol = clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.1, -0.1]), theta_hat0=jnp.zeros(5), t1=2.0,
                       n_save=3, max_steps=20000)
    assert clx.STATUS_NAMES[int(sol.status)] in ("ok", "max_steps")  # large k: stiff; never an exception
