"""The batch axis sharded over two forced host devices gives the one-device results.

Each check runs in a fresh Python process: ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
must be set before jax starts, and the test session's jax is already running.
"""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_with_devices(code: str, devices: int = 2, timeout: int = 600) -> dict:
    """Run ``code`` in a subprocess with ``devices`` host devices; it prints one JSON line last."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        f"--xla_force_host_platform_device_count={devices} --xla_cpu_multi_thread_eigen=false"
    )
    env["JAX_ENABLE_X64"] = "1"
    env["CLX_CACHE_DIR"] = "off"
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


SIMULATE = """
    import json
    import jax, jax.numpy as jnp, numpy as np
    import clx
    from clx.simulation._sharding import shard_batch, sharded_vmap, batch_sharding

    assert jax.config.jax_enable_x64 and jax.local_device_count() == 2, jax.devices()
    system = clx.systems.TwoLinkPlanar()
    traj = clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=jnp.linspace(0.5, 5.0, 20))

    def run(q0):
        s = clx.simulate(system, clx.controllers.FSFB(), traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=6.0, n_save=7)
        return dict(q=s.q, theta_hat=s.theta_hat, tau=s.tau, y_norm=s.y_norm, status=s.status, steps=s.num_steps,
                    stack_U=s.stack_U)

    q0s = jax.random.uniform(jax.random.PRNGKey(0), (NRUNS, 2), minval=-0.5, maxval=0.5)
    one = jax.jit(jax.vmap(run))(q0s)
    sharded = shard_batch(jax.vmap(run))
    two = sharded(q0s)
    devices_used = sorted({d.id for d in sharded.place(q0s)[0].sharding.device_set})
    three = sharded_vmap(run, (q0s,))
    diff = {k: float(np.max(np.abs(np.asarray(one[k], float) - np.asarray(two[k], float)))) for k in one}
    diff3 = max(float(np.max(np.abs(np.asarray(one[k], float) - np.asarray(three[k], float)))) for k in one)
    scale = {k: float(np.max(np.abs(np.asarray(one[k], float)))) for k in one}
    print(json.dumps(dict(diff=diff, diff3=diff3, scale=scale, devices_used=devices_used,
                          shape=list(np.shape(two["q"])), statuses=np.asarray(two["status"]).tolist())))
"""


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
@pytest.mark.parametrize("nruns", [7])  # 7 runs on 2 devices: padded to 8, the padding dropped
def test_sharded_vmap_of_simulate_equals_one_device(nruns):
    out = run_with_devices(SIMULATE.replace("NRUNS", str(nruns)))
    assert out["devices_used"] == [0, 1]
    assert out["shape"] == [nruns, 7, 2]
    assert out["statuses"] == [0] * nruns
    for name, d in out["diff"].items():
        assert d <= 1e-12 * max(1.0, out["scale"][name]), (name, d)
    assert out["diff3"] <= 1e-12 * max(1.0, max(out["scale"].values()))


def test_shard_batch_helpers_on_one_device():
    """Without forced devices the wrapper is a plain jit (and pads nothing)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from clx.simulation._sharding import shard_batch

    f = shard_batch(lambda x: {"y": 2.0 * x["a"][:, None] + x["b"][:, :1]}, devices=jax.local_devices()[:1])
    a, b = np.arange(5.0), np.ones((5, 3))
    out = f({"a": a, "b": b})
    np.testing.assert_array_equal(np.asarray(out["y"]), 2 * a[:, None] + 1)
    assert f.num_devices == 1 and f.padded_size(5) == 5
    with pytest.raises(ValueError, match="leading"):
        f({"a": jnp.zeros(3), "b": jnp.zeros((4, 3))})


MONTE_CARLO = """
    import json, sys
    import jax, pandas as pd
    import clx
    out = sys.argv[1]
    clx.run_experiment("configs/default.yaml", out, progress=False,
                       overrides=["n_samples=6", "chunk_size=3", "t1=3.0", "output.n_save=11", "output.plots=false"])
    print(json.dumps(dict(devices=jax.local_device_count())))
"""


@pytest.mark.slow
def test_monte_carlo_chunks_sharded_equal_one_device(tmp_path):
    """``clx.run_experiment`` splits each chunk over the host's devices (chunk of 3: padded to 4)."""
    import pandas as pd

    tables = {}
    for devices in (1, 2):
        out = tmp_path / f"d{devices}"
        code = MONTE_CARLO.replace("sys.argv[1]", repr(str(out)))
        assert run_with_devices(code, devices)["devices"] == devices
        tables[devices] = pd.read_parquet(out / "summary.parquet")
    assert len(tables[1]) == 6
    # the decay-phase rates come out of a fixed number of damped Gauss-Newton steps, which carry the
    # last-bit differences of a sharded program up to ~1e-9 relative: compared at 1e-7, the rest at 1e-10
    fitted = [c for c in tables[1].columns if c.startswith("decay_rate_")]
    assert fitted
    pd.testing.assert_frame_equal(tables[1][fitted], tables[2][fitted], check_exact=False, rtol=1e-7, atol=1e-12)
    rest = tables[1].columns.difference(fitted)
    pd.testing.assert_frame_equal(tables[1][rest], tables[2][rest], check_exact=False, rtol=1e-10, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# `clx run` splits a CPU host into one device per core (CLX_HOST_DEVICES, clx.experiments._jax_setup)
# ----------------------------------------------------------------------------------------------


def test_host_device_count_reads_clx_host_devices(monkeypatch):
    from clx.experiments import _jax_setup as jax_setup

    for auto in ("auto", "", " AUTO "):
        monkeypatch.setenv("CLX_HOST_DEVICES", auto)
        assert jax_setup.host_device_count() == jax_setup.usable_cores() <= len(os.sched_getaffinity(0))
    monkeypatch.setenv("CLX_HOST_DEVICES", " 3 ")
    assert jax_setup.host_device_count() == 3
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv("CLX_HOST_DEVICES", bad)
        with pytest.raises(ValueError, match="CLX_HOST_DEVICES must be a positive whole number or 'auto'"):
            jax_setup.host_device_count()


def test_usable_cores_reads_a_cgroup_cpu_quota(monkeypatch):
    import builtins

    from clx.experiments import _jax_setup as jax_setup

    real_open = builtins.open
    for text, expected in (("250000 100000\n", 3), ("max 100000\n", None), ("50000 100000\n", 1)):
        monkeypatch.setattr(builtins, "open", lambda path, *a, text=text, **k: __import__("io").StringIO(text)
                            if path == "/sys/fs/cgroup/cpu.max" else real_open(path, *a, **k))
        cores = len(os.sched_getaffinity(0))
        assert jax_setup.usable_cores() == (cores if expected is None else min(cores, expected))


def test_split_host_devices_leaves_a_given_count_and_a_started_backend_alone(monkeypatch):
    from clx.experiments import _jax_setup as jax_setup

    monkeypatch.setattr(jax_setup, "_backend_started", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
    assert jax_setup.split_host_devices(3)
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=false --xla_force_host_platform_device_count=3"
    assert not jax_setup.split_host_devices(4)  # XLA_FLAGS already says how many
    assert os.environ["XLA_FLAGS"].count("device_count") == 1
    monkeypatch.setenv("XLA_FLAGS", "")
    assert not jax_setup.split_host_devices(1)  # one device: nothing to ask for
    monkeypatch.setattr(jax_setup, "_backend_started", lambda: True)
    assert not jax_setup.split_host_devices(2) and os.environ["XLA_FLAGS"] == ""


def test_clx_run_refuses_a_bad_clx_host_devices_before_any_work(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from clx.cli._main import main

    monkeypatch.setenv("CLX_HOST_DEVICES", "many")
    out = tmp_path / "never"
    r = CliRunner().invoke(main, ["run", str(ROOT / "configs" / "default.yaml"), "--out", str(out)])
    assert r.exit_code == 2 and "CLX_HOST_DEVICES must be a positive whole number" in r.output
    assert not out.exists()


@pytest.mark.slow
def test_clx_run_splits_the_host_into_one_device_per_core_by_default(tmp_path):
    """`clx run` in a fresh process with CLX_HOST_DEVICES unset ("auto") and no device count in
    XLA_FLAGS: its chunks run on one device per core, with the results of a one-device run."""
    import pandas as pd

    cores = len(os.sched_getaffinity(0))
    if cores < 2:
        pytest.skip("one core: nothing to split")
    results = {}
    for devices in ("auto", "1"):
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "CLX_HOST_DEVICES")}
        if devices == "1":
            env["CLX_HOST_DEVICES"] = "1"
        out = tmp_path / devices
        r = subprocess.run([sys.executable, "-m", "clx.cli", "run", str(ROOT / "configs" / "default.yaml"), "--out", str(out),
                            "--no-progress", "--set", "n_samples=8", "--set", "chunk_size=8", "--set", "t1=2.0",
                            "--set", "output.plots=false"], cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=600)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        manifest = json.loads((out / "manifest.json").read_text())
        # the devices the worker split each chunk over (chunk stats), not the merging process's
        results[devices] = (manifest["all_chunks"]["devices"], pd.read_parquet(out / "summary.parquet"))
    assert results["auto"][0] == [min(cores, 8)] and results["1"][0] == [1]
    a, b = results["auto"][1], results["1"][1]
    assert (a["status"] == b["status"]).all()
    for col in ("e_final", "theta_tilde_final", "rate_e"):
        assert float((a[col] - b[col]).abs().max()) <= 1e-7, col
