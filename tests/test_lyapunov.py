"""The proof's Lyapunov step along runs (clx/simulation/_lyapunov.py): the terms of dV/dt against a
numerical derivative of V and the cross term against numpy; the first violation of dV/dt <= bound
on synthetic series; the contract's default (a law that names no Lyapunov function)."""

import jax.numpy as jnp
import numpy as np
import pytest

import clx
from clx.simulation._lyapunov import lyapunov_metrics, lyapunov_names, lyapunov_series, vdot_bound_violation

SYSTEM = clx.systems.TwoLinkPlanar()
TRAJ = clx.trajectories.SinusoidRamp()
INSTANTS = np.linspace(0.5, 2.0, 5)
H = 1e-3  # the dense saves' spacing in the windows where dV/dt is differentiated
WINDOWS = [(0.1, 0.45), (1.3, 1.6), (2.2, 3.2)]  # before the first instant, between two, after the last


def test_the_first_violation_is_found_after_the_stack_completes_and_only_there():
    ts = np.linspace(0.0, 10.0, 101)
    bound = -np.ones_like(ts)
    vdot = -2.0 * np.ones_like(ts)
    vdot[[10, 40, 70]] = 0.5  # above the bound at t = 1, 4, 7
    at = float(vdot_bound_violation(jnp.asarray(ts), jnp.asarray(vdot), jnp.asarray(bound), 3.0))
    assert at == pytest.approx(4.0)  # t = 1 is before the stack completes (t_from = 3)
    assert np.isnan(float(vdot_bound_violation(jnp.asarray(ts), jnp.asarray(-2.0 + 0 * ts), jnp.asarray(bound), 0.0)))
    assert np.isnan(float(vdot_bound_violation(jnp.asarray(ts), jnp.asarray(vdot), jnp.full(101, jnp.nan), 0.0)))
    at_rounding = vdot_bound_violation(jnp.asarray(ts), jnp.asarray(bound * (1 - 1e-12)), jnp.asarray(bound), 0.0)
    assert np.isnan(float(at_rounding))  # equality up to rounding is no violation


def test_a_law_without_a_lyapunov_function_gives_no_series():
    assert lyapunov_names(clx.controllers.OFBGradient(), SYSTEM, TRAJ) == ()
    names = lyapunov_names(clx.controllers.FSFB(), SYSTEM, TRAJ)
    assert names[:3] == ("V", "vdot", "vdot_bound") and "cl_residual" in names


@pytest.mark.slow  # one dense-grid run (a program of its own): the default run stays under 10 minutes on 2 cores
def test_the_terms_sum_to_the_derivative_of_v_and_the_cross_term_matches_numpy():
    """dV/dt from the law's terms against a 5-point central difference of the saved V (spacing 1e-3,
    rtol 1e-10): to 1e-7 where no instant intervenes. The cross term -k_theta th~^T sum Y_i^T Omega_i
    over the entries recorded by t, in numpy from the saved state and the stack: to 1e-10."""
    ctrl = clx.controllers.FSFB(kn1=0.1, kn2=100.0)
    stack = clx.Stack(times=jnp.asarray(INSTANTS))
    dense = [np.linspace(a, b, int(round((b - a) / H)) + 1) for a, b in WINDOWS]
    ts = np.unique(np.concatenate([np.linspace(0.0, 4.0, 41), *dense]))
    sol = clx.simulate(SYSTEM, ctrl, TRAJ, stack, q0=jnp.array([0.4, -0.3]), theta_hat0=jnp.zeros(5), t1=4.0,
                       ts=ts, save_state=True, rtol=1e-10, atol=1e-12)
    entry_times = jnp.asarray(INSTANTS)[None]
    V, terms, bound = lyapunov_series(ctrl, SYSTEM, TRAJ, sol, entry_times)
    V, vdot = np.asarray(V), np.asarray(sum(terms.values()))
    for a, b in WINDOWS:
        i = np.flatnonzero((ts >= a) & (ts <= b))[2:-2]
        numerical = (-V[i + 2] + 8 * V[i + 1] - 8 * V[i - 1] + V[i - 2]) / (12 * H)
        assert np.max(np.abs(numerical - vdot[i])) <= 1e-7 * max(1.0, np.max(np.abs(vdot[i])))

    theta = np.asarray(SYSTEM.theta)
    Y, U = np.asarray(sol.stack_Y[0]), np.asarray(sol.stack_U[0])
    th_tilde = theta - np.asarray(sol.theta_hat)
    seen = INSTANTS[None, :] <= ts[:, None]  # (T, N)
    residual_sum = np.einsum("tn,nip,ni->tp", seen, Y, U - np.einsum("nip,p->ni", Y, theta))
    cross = -float(ctrl.k_theta) * np.einsum("tp,tp->t", th_tilde, residual_sum)
    np.testing.assert_allclose(np.asarray(terms["cl_residual"]), cross, rtol=1e-10, atol=1e-12)

    columns, series = lyapunov_metrics(ctrl, SYSTEM, TRAJ, sol, entry_times)
    names = lyapunov_names(ctrl, SYSTEM, TRAJ)
    assert series.shape == (len(ts), len(names))
    np.testing.assert_allclose(np.asarray(series[:, names.index("vdot")]), vdot, rtol=1e-13, atol=1e-12)
    at = float(columns["vdot_bound_violated_at"])
    if np.isfinite(at):  # the named term is the largest at the first violation (numpy's argmax of the terms)
        row = int(np.searchsorted(ts, at))
        largest = max(terms, key=lambda k: float(terms[k][row]))
        assert names[3 + int(columns["vdot_breaking_term"])] == largest
        assert vdot[row] > float(bound[row]) and at >= INSTANTS[-1]


def _recorded_folder(tmp_path):
    """A folder as the store records it: 5 ok runs with a bound (2 break it: the cross term, then the
    damping term), 1 run whose theorem gives no bound, 1 failed run; one kept series."""
    import pandas as pd
    import xarray as xr

    from clx.report._inputs import Folder

    terms = ["cl_decrease", "cl_residual", "damping", "model_residual", "position", "robust"]
    df = pd.DataFrame(dict(
        status=["ok"] * 6 + ["max_steps"],
        rate_theorem=[0.05] * 5 + [np.nan, 0.05],
        vdot_bound_violated_at=[12.0, np.nan, 30.0, np.nan, np.nan, np.nan, np.nan],
        vdot_breaking_term=[1, -1, 2, -1, -1, -1, -1],
    ))
    t = np.linspace(0.0, 1.0, 11)
    series = np.random.default_rng(0).normal(size=(1, t.size, 3 + len(terms)))
    traj = xr.Dataset({"lyapunov": (("sample", "time", "term"), series)},
                      coords=dict(sample=[0], time=t, term=["V", "vdot", "vdot_bound", *terms]))
    return Folder(path=tmp_path / "conditions", config=dict(name="conditions"), manifest=dict(rules=dict(lyapunov="RULE")),
                  facts=[{}], df=df, meta=dict(experiment="rates", label="inside (kn01)/(kn02)"), ts=None, traj=traj)


def test_the_report_counts_violations_over_runs_with_a_bound_and_names_the_breaking_term(tmp_path):
    from clx.report._lyapunov_section import lyapunov_rows, lyapunov_section
    from clx.report._text import Writer

    folder = _recorded_folder(tmp_path)
    rows = lyapunov_rows(folder)
    assert rows["n"] == 5 and rows["k"] == 2 and rows["median_at"] == 21.0
    assert rows["counts"] == {"cl_residual": 1, "damping": 1}
    rep = Writer([folder], tmp_path / "report.md")
    lyapunov_section(rep)
    text = "\n".join(rep.lines)
    assert "## Lyapunov evidence" in text and "RULE" in text and "| inside (kn01)/(kn02) | 5 | 2 (40.0 %" in text
    assert (tmp_path / "figures" / "lyapunov_conditions.png").exists()


@pytest.mark.parametrize("config, overrides, message", [
    ("thm2_ofb_gradient.yaml", [], "controller 'ofb_gradient' names no Lyapunov function"),
    ("thm1_fsfb.yaml", ["perturbation={noise_rms: 0.01}"], "needs the exact loop"),
])
def test_lyapunov_output_is_refused_where_the_terms_would_not_be_the_proofs(config, overrides, message):
    from clx.experiments import ConfigError, load_config
    from tiny_results import ROOT

    with pytest.raises(ConfigError, match="output.lyapunov") as err:
        load_config(ROOT / "configs" / config, ["output.lyapunov=true", *overrides])
    assert message in str(err.value)
    load_config(ROOT / "configs" / config, overrides)  # the same config without it is accepted
    load_config(ROOT / "configs" / "thm1_fsfb.yaml", ["output.lyapunov=true", "perturbation={noise_rms: 0.0}"])
