"""Monte Carlo engine: the summary table, chunk-size invariance, resume, processes, failures,
reproducibility, streamed time series and plots. Small runs: 12 samples, t1 = 2 s."""

import copy
import json

import numpy as np
import pandas as pd
import pytest
import xarray as xr

import clx
from clx.experiments import _runner as runner
from clx.results._histograms import QUANTILES, histogram_quantiles
from clx.experiments._jax_setup import configure_xla_cpu
from clx.experiments._sampling import make_plan

configure_xla_cpu()  # at collection, before any test starts jax's backend (see its docstring)

BASE = {
    "name": "mc-test",
    "seed": 3,
    "n_samples": 12,
    "chunk_size": 4,
    "t1": 2.0,
    "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb", "gains": {"alpha": 2.0, "kp": 20.0, "kr": 20.0, "gamma": 5.0}},
    "stack": {"times": {"linspace": [0.25, 1.5, 6]}},
    "sampling": {"q0": {"uniform": [-0.5, 0.5]}, "theta": {"relative_uniform": 0.2}},
    "solver": {"rtol": 1e-6, "atol": 1e-8, "max_steps": 2000},
    "output": {"n_save": 9, "n_trajectories": 12, "plots": False},
}
FLOAT_COLUMNS = ["e_final", "theta_tilde_final", "rate_e", "rate_theta", "rate_y", "certified_rate", "kappa",
                 "lambda_min_stack", "stack_floor", "e_max", "y0_norm"]
INPUT_COLUMNS = ["q0_0", "q0_1"] + [f"theta_{k}" for k in range(5)] + [f"theta_hat0_{k}" for k in range(5)]


def config(**changes):
    cfg = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        node = cfg
        *head, last = dotted.split("__")
        for part in head:
            node = node.setdefault(part, {})
        node[last] = value
    return cfg


def run(cfg, out, **kw):
    return clx.experiments.run(cfg, out, progress=False, **kw)


def table(out):
    return pd.read_parquet(out / "summary.parquet")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "ref"
    run(config(output__plots=True), out)
    return out


def assert_same_results(a, b, *, exact=False):
    """Identical inputs and statuses; measurements equal (to rounding unless ``exact``)."""
    assert list(a.columns) == list(b.columns)
    assert list(a["sample"]) == list(b["sample"])
    assert list(a["status"]) == list(b["status"])
    np.testing.assert_array_equal(a[INPUT_COLUMNS].to_numpy(), b[INPUT_COLUMNS].to_numpy())
    if exact:
        pd.testing.assert_frame_equal(a, b)
    else:
        # a batch of another size is vectorised differently by XLA: equal to rounding, amplified
        # by the adaptive step sequence, not bit for bit
        np.testing.assert_allclose(a[FLOAT_COLUMNS].to_numpy(), b[FLOAT_COLUMNS].to_numpy(), rtol=1e-7, atol=1e-12)


def test_summary_has_one_row_per_sample_and_the_contract_columns(reference):
    t = table(reference)
    assert len(t) == 12
    assert list(t["sample"]) == list(range(12))
    required = ["sample", "status", "e_final", "theta_tilde_final", "rate_e", "rate_theta", "rate_y",
                "certified_rate", "kappa", "lambda_min_stack", "assumption1", "success"] + INPUT_COLUMNS
    assert set(required) <= set(t.columns), set(required) - set(t.columns)
    assert set(t["status"]) <= set(clx.STATUS_NAMES)
    assert t["assumption1"].all()
    # sampled inputs honour their distributions; theta_hat0 is the fixed default 0
    assert t[["q0_0", "q0_1"]].abs().max().max() <= 0.5
    nominal = np.asarray(clx.systems.TwoLinkPlanar().theta)
    rel = t[[f"theta_{k}" for k in range(5)]].to_numpy() / nominal - 1
    assert np.abs(rel).max() <= 0.2 and np.abs(rel).max() > 0.05
    assert (t[[f"theta_hat0_{k}" for k in range(5)]] == 0).all().all()
    assert len(np.unique(t["q0_0"])) == 12


def test_results_folder_contents(reference):
    for name in ("config.yaml", "manifest.json", "summary.parquet", "timeseries.nc", "trajectories.nc"):
        assert (reference / name).stat().st_size > 0, name
    m = json.loads((reference / "manifest.json").read_text())
    assert m["seed"] == 3 and m["n_samples_total"] == 12
    assert sum(m["counts_by_status"].values()) == 12
    assert m["counts_by_status"]["ok"] == int((table(reference)["status"] == "ok").sum())
    assert m["compile_time_s"] >= 0 and m["run_time_s"] > 0 and m["peak_rss_mb"] > 0
    for pkg in ("jax", "jaxlib", "diffrax", "equinox", "numpy"):
        assert m["versions"][pkg]
    assert m["device"]["cpu_count"] >= 1 and m["device"]["jax_devices"]
    # the resolved config reproduces the experiment
    assert clx.load_config(reference / "config.yaml").fingerprint() == clx.load_config(config(output__plots=True)).fingerprint()


def test_each_plot_file_is_written_and_non_empty(reference):
    for name in ("rates.png", "envelope_e.png", "envelope_theta_tilde.png", "envelope_y.png", "final_error.png"):
        data = (reference / "plots" / name).read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not (reference / "plots" / "success_map.png").exists()  # no sweep here


def test_kappa_is_the_theorem_constant_of_each_sampled_plant(reference):
    t = table(reference)
    for i in (0, 7):
        theta = t.loc[i, [f"theta_{k}" for k in range(5)]].to_numpy(float)
        system = clx.systems.TwoLinkPlanar(theta=theta)
        expected = clx.simulation._metrics.theorem_constant(system, clx.controllers.FSFB(**BASE["controller"]["gains"]))
        assert t.loc[i, "kappa"] == pytest.approx(expected, rel=1e-10)


def test_trajectories_match_the_summary(reference):
    t = table(reference)
    with xr.open_dataset(reference / "trajectories.nc") as ds:
        assert list(ds["sample"].values) == list(range(12))
        np.testing.assert_allclose(ds["e_norm"].isel(time=-1).values, t["e_final"], rtol=1e-12)
        np.testing.assert_allclose(ds["q"].isel(time=0).values, t[["q0_0", "q0_1"]].to_numpy(), rtol=1e-12)
        np.testing.assert_allclose(ds["theta_tilde_norm"].isel(time=-1).values, t["theta_tilde_final"], rtol=1e-12)


def test_streamed_quantiles_agree_with_exact_quantiles_of_the_runs(reference):
    """Quantile bands come from merged per-chunk histograms; the exact quantiles over the 12 full
    trajectories must lie within one bin (20/240 decades) of them."""
    with xr.open_dataset(reference / "timeseries.nc") as ts, xr.open_dataset(reference / "trajectories.nc") as tr:
        width = 20 / 240
        for var in ("e_norm", "theta_tilde_norm", "y_norm"):
            assert int(ts[f"{var}_hist"].sum("bin").isel(time=3)) == 12
            for q in (0.25, 0.5, 0.75):
                exact = np.quantile(np.log10(tr[var].values), q, axis=0, method="inverted_cdf")
                approx = np.log10(ts[var].sel(quantile=q).values)
                assert np.all(np.abs(approx - exact) <= width + 1e-9), (var, q, approx - exact)


def test_histogram_quantiles_on_known_data():
    rng = np.random.default_rng(0)
    x = rng.normal(-3, 1, 20000)
    counts = np.histogram(x, bins=240, range=(-14, 6))[0]
    got = np.log10(histogram_quantiles(counts, -14, 6))
    np.testing.assert_allclose(got, np.quantile(x, QUANTILES), atol=0.03)
    assert np.isnan(histogram_quantiles(np.zeros(240), -14, 6)).all()


@pytest.mark.slow  # another batch size is another program (~20 s): the default run stays under 10 minutes
def test_chunk_size_does_not_change_the_table(reference, tmp_path):
    out = run(config(chunk_size=8), tmp_path / "c8")  # 2 chunks, the last one padded
    assert len(list((out / "chunks").glob("chunk-*.parquet"))) == 2
    assert_same_results(table(out), table(reference))


def test_same_seed_same_table_other_seed_other_inputs(reference, tmp_path):
    out = run(config(output__plots=True), tmp_path / "again")
    assert_same_results(table(out), table(reference), exact=True)
    plan = make_plan(clx.load_config(config(seed=4)), tmp_path / "unused")
    other = plan.sample_inputs(np.arange(12))
    assert not np.allclose(other["q0"], table(reference)[["q0_0", "q0_1"]].to_numpy())


def test_sample_inputs_depend_on_the_sample_index_only():
    plan = make_plan(clx.load_config(config()), "unused")
    full = plan.sample_inputs(np.arange(12))
    part = plan.sample_inputs(np.array([7, 3, 11]))
    for k in ("q0", "theta", "m1"):
        np.testing.assert_array_equal(part[k], full[k][[7, 3, 11]])


def test_resume_after_an_interrupted_run(reference, tmp_path, monkeypatch):
    out = tmp_path / "resume"
    real = runner.run_chunk
    calls = []

    def dies_after_two(plan, c, **kw):
        if len(calls) == 2:
            raise KeyboardInterrupt("killed")
        calls.append(c)
        return real(plan, c, **kw)

    monkeypatch.setattr(runner, "run_chunk", dies_after_two)
    with pytest.raises(KeyboardInterrupt):
        run(config(output__plots=True), out)
    done = sorted((out / "chunks").glob("chunk-*.parquet"))
    assert [p.name for p in done] == ["chunk-00000.parquet", "chunk-00001.parquet"]
    assert not (out / "summary.parquet").exists()
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk-*")}
    # a write killed half way leaves only a temporary file, which is not taken for a chunk
    (out / "chunks" / ".chunk-00002.parquet.tmp-99999").write_bytes(b"partial")

    calls.clear()
    monkeypatch.setattr(runner, "run_chunk", lambda plan, c, **kw: (calls.append(c), real(plan, c, **kw))[1])
    run(config(output__plots=True), out)
    assert calls == [2]  # only the missing chunk was computed
    assert all(p.stat().st_mtime_ns == m for p, m in mtimes.items())
    assert not list((out / "chunks").glob(".*tmp*"))
    assert_same_results(table(out), table(reference), exact=True)
    # running a finished folder again computes nothing and re-merges the same table
    calls.clear()
    run(config(output__plots=True), out)
    assert calls == []
    assert_same_results(table(out), table(reference), exact=True)


def test_a_folder_of_another_experiment_is_refused(reference, tmp_path):
    with pytest.raises(clx.ConfigError, match="another experiment"):
        run(config(seed=99), reference)


def test_processes_split_the_chunks_and_the_last_one_merges(reference, tmp_path, monkeypatch):
    out = tmp_path / "multi"
    real = runner.run_chunk
    calls = []
    monkeypatch.setattr(runner, "run_chunk", lambda plan, c, **kw: (calls.append(c), real(plan, c, **kw))[1])
    run(config(output__plots=True), out, process_index=1, process_count=2)
    assert calls == [1] and not (out / "summary.parquet").exists()
    run(config(output__plots=True), out, process_index=0, process_count=2)
    assert calls == [1, 0, 2]
    assert_same_results(table(out), table(reference), exact=True)


def test_failing_samples_do_not_poison_their_chunk_and_sweeps_are_mapped(reference, tmp_path):
    """A sweep over kp (20, and an absurd 1e9 that exhausts max_steps) and over dq0 (0, and a
    deliberate violation of Assumption 1): the kp = 20, dq0 = 0 grid point, which shares chunks
    with the failing runs, reproduces the reference run sample for sample."""
    cfg = config(chunk_size=8, output__plots=True)
    cfg["controller"]["gains"]["kp"] = {"grid": [20.0, 1.0e9]}
    cfg["sampling"]["dq0"] = {"grid": [0.0, 0.3]}
    cfg["sampling"]["violate_assumption1"] = True
    out = run(cfg, tmp_path / "sweep")
    t = table(out)
    assert len(t) == 4 * 12
    assert list(t["grid_point"]) == [g for g in range(4) for _ in range(12)]
    # grid order: kp outer, dq0 inner
    np.testing.assert_array_equal(t["kp"], np.repeat([20.0, 20.0, 1e9, 1e9], 12))
    np.testing.assert_array_equal(t["dq0_0"], np.tile(np.repeat([0.0, 0.3], 12), 2))
    assert (t["assumption1"] == (t["dq0_0"] == 0)).all()
    stiff = t[t["kp"] == 1e9]
    assert (stiff["status"] == "max_steps").all() and stiff["e_final"].isna().all() and not stiff["success"].any()
    good = t[t["grid_point"] == 0].reset_index(drop=True)
    ref = table(reference)
    assert (good["status"] == "ok").all()
    np.testing.assert_array_equal(good[INPUT_COLUMNS].to_numpy(), ref[INPUT_COLUMNS].to_numpy())  # common random numbers
    np.testing.assert_allclose(good[FLOAT_COLUMNS].to_numpy(), ref[FLOAT_COLUMNS].to_numpy(), rtol=1e-7, atol=1e-12)
    violated = t[t["grid_point"] == 1]
    assert (violated["status"] == "ok").all()
    assert not np.allclose(violated["e_final"].to_numpy(), good["e_final"].to_numpy())
    assert (out / "plots" / "success_map.png").stat().st_size > 5000
    with xr.open_dataset(out / "timeseries.nc") as ts:
        assert ts["e_norm"].dims == ("quantile", "grid_point", "time")
        np.testing.assert_array_equal(ts["kp"].values, [20.0, 20.0, 1e9, 1e9])
        # the failed runs have no values after their first save time
        assert int(ts["e_norm_missing"].sel(grid_point=2).isel(time=-1)) == 12
    m = json.loads((out / "manifest.json").read_text())
    assert m["counts_by_status"] == {"ok": 24, "max_steps": 24, "diverged": 0}
    # run facts per grid point, with that grid point's gains and samples
    assert [f["grid_index"] for f in m["facts"]] == [0, 1, 2, 3]
    assert [f["gains"]["kp"] for f in m["facts"]] == [20.0, 20.0, 1e9, 1e9]
    for f in m["facts"]:
        rows = t[t["grid_point"] == f["grid_index"]]
        assert f["m1"] == rows["m1"].min()
        assert f["e0_max"] == pytest.approx(float(np.max(np.linalg.norm(
            np.asarray(f["qd0"]) - rows[["q0_0", "q0_1"]].to_numpy(), axis=1))), rel=1e-12)


def test_a_samples_inertia_bounds_are_those_of_its_own_plant():
    """``m1, m2`` of every sample are ``clx.systems.inertia_bounds`` of its sampled plant, whatever
    other samples are computed with it (one sample, a few, all)."""
    plan = make_plan(clx.load_config(config()), "unused")
    full = plan.sample_inputs(np.arange(12))
    alone = make_plan(clx.load_config(config()), "unused").sample_inputs(np.array([5]))
    for i in (0, 5, 11):
        ref = clx.systems.inertia_bounds(clx.systems.TwoLinkPlanar(theta=full["theta"][i]))
        assert (full["m1"][i], full["m2"][i]) == pytest.approx(ref, rel=1e-12)
    assert (alone["m1"][0], alone["m2"][0]) == (full["m1"][5], full["m2"][5])


THREE_LINK = dict(name="mc-three-link", seed=1, n_samples=3, t1=0.4, system={"name": "three_link_planar"},
                  controller={"name": "ofb_composite", "gains": {"k": 5.0, "ks": 20.0}},
                  stack={"times": {"linspace": [0.1, 0.3, 3]}},
                  sampling={"q0": {"uniform": [-0.5, 0.5]}, "theta": {"relative_uniform": 0.15}},
                  solver={"max_steps": 2000}, output={"n_save": 3, "n_trajectories": 0, "plots": False})


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
def test_three_link_m1_m2_kappa_are_the_theorem_constants_whatever_the_chunk(tmp_path):
    """n = 3 (configurations off a grid): each row's m1, m2 and kappa equal
    ``clx.systems.inertia_bounds`` / ``clx.theorem_constant`` of that row's plant, in runs with
    chunks of 3 and of 2 (a different batch)."""
    tables = [table(run(dict(THREE_LINK, chunk_size=size), tmp_path / f"c{size}")) for size in (3, 2)]
    ctrl = clx.controllers.OFBComposite(**THREE_LINK["controller"]["gains"])
    for t in tables:
        for i in range(3):
            system = clx.systems.ThreeLinkPlanar(theta=t.loc[i, [f"theta_{k}" for k in range(9)]].to_numpy(float),
                                                 check=False)
            m1, m2 = clx.systems.inertia_bounds(system)
            assert (t.loc[i, "m1"], t.loc[i, "m2"]) == pytest.approx((m1, m2), rel=1e-12)
            assert t.loc[i, "kappa"] == pytest.approx(clx.theorem_constant(system, ctrl), rel=1e-10)
    np.testing.assert_array_equal(tables[0][["m1", "m2", "kappa"]].to_numpy(), tables[1][["m1", "m2", "kappa"]].to_numpy())


def test_manifest_records_the_run_facts_of_every_grid_point(reference):
    m = json.loads((reference / "manifest.json").read_text())
    assert m["controller"] == {"name": "fsfb", "cls": "clx.controllers._paper_laws.FSFB", "builtin": True}
    (facts,) = m["facts"]
    assert facts["grid_index"] == 0 and facts["n"] == 2 and facts["p"] == 5
    assert facts["stack_size"] == 6
    np.testing.assert_allclose(facts["stack_times"], np.linspace(0.25, 1.5, 6))
    t = table(reference)
    assert facts["m1"] == t["m1"].min() and facts["m2"] == t["m2"].max()
    system, traj = clx.systems.TwoLinkPlanar(), clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=np.linspace(0.25, 1.5, 6))
    assert facts["lambda_min"] == pytest.approx(float(clx.stack_lambda_min(system, traj, stack, 5.0)), rel=1e-9)
    np.testing.assert_allclose(facts["qd0"], np.asarray(traj.position(0.0)))
    assert {c["name"] for c in facts["conditions"]} >= {"kn01", "kn02"}
    loaded = clx.experiments.load(reference)
    assert loaded.facts == m["facts"] and len(loaded.table) == 12 and "e_norm" in loaded.timeseries


@pytest.mark.slow
@pytest.mark.timed  # a worker gaining under 1 CPU s in 5 s counts as hung: run alone (.ci/run)
def test_a_hung_worker_is_replaced_and_the_run_completes(reference, tmp_path, monkeypatch):
    """The isolated mode computes in a spawned worker; here the worker hangs once at chunk 1 (fault
    injection: it sleeps, using no CPU, as the XLA:CPU deadlock does), the supervisor kills it when
    its CPU time stops growing, and a new worker resumes."""
    marker = tmp_path / "hung-once"
    monkeypatch.setenv("CLX_FAULT_HANG_ONCE", f"1:{marker}")
    out = run(config(output__plots=True), tmp_path / "isolated", isolate=True, stall_timeout=5)
    assert marker.exists()  # the fault really fired
    m = json.loads((out / "manifest.json").read_text())
    assert m["isolated"] and m["worker_restarts"] == 1 and m["chunks_computed"] == 3
    # another process, another compilation: equal to rounding, as for another batch shape
    assert_same_results(table(out), table(reference))


@pytest.mark.slow  # another program (~20 s)
def test_lockstep_chunks_give_the_table_to_the_tolerance(reference, tmp_path):
    """``solver: {lockstep: true}``: the same samples, statuses and successes; the measurements
    agree to the solve's tolerance (each run's steps are the chunk's, not its own)."""
    out = tmp_path / "lock"
    run(config(solver__lockstep=True), out)
    a, b = table(reference), table(out)
    assert list(a["sample"]) == list(b["sample"]) and list(a["status"]) == list(b["status"])
    assert list(a["success"]) == list(b["success"])
    np.testing.assert_array_equal(a[INPUT_COLUMNS].to_numpy(), b[INPUT_COLUMNS].to_numpy())
    for column in ("e_final", "theta_tilde_final", "e_max"):
        np.testing.assert_allclose(b[column], a[column], rtol=1e-3, atol=1e-7)
    assert len(set(b["num_steps"])) < len(set(a["num_steps"]))
