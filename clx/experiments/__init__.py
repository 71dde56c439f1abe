"""Monte Carlo experiments: configs, runs, results folders, reports, scaling out.

    import clx.experiments as ex
    folder = ex.run("configs/thm1_fsfb.yaml", "runs/thm1", overrides=["n_samples=64"])
    results = ex.load(folder)              # .table, .timeseries, .manifest, .config, .facts
    ex.report([folder], "report.md")
    ex.radius_search("configs/region_fsfb.yaml", "runs/region-fsfb")   # R*(gain): docs/region.md

    # your own law, defined in a notebook cell (checked like a file's; runs in this process):
    folder = ex.run(config_dict, "runs/mine", controller=MyLaw)

For scale-out engines: ``make_plan`` -> ``pending_chunks`` -> ``run_chunk`` (per chunk, anywhere
the folder is reachable) -> ``merge_results``; ``batch_function(plan)`` is the vmapped per-sample
measurement, ``shard_batch`` / ``sharded_vmap`` split a batch over a host's devices, and
``enable_compilation_cache`` shares compiled programs between processes.
"""

from ._cache import cache_dir as cache_dir, enable_compilation_cache as enable_compilation_cache
from .._errors import ConfigError as ConfigError
from ..results._histograms import histogram_quantiles as histogram_quantiles
from ._falsify import CLAIMS as CLAIMS, falsify as falsify
from ._search import (
    SearchResult as SearchResult, SearchSpace as SearchSpace, Scores as Scores, search as search,
)
from ._jax_setup import configure_xla_cpu as configure_xla_cpu, split_host_devices as split_host_devices
from ._loading import load_config as load_config
from ._measure import batch_function as batch_function, measure_sample as measure_sample
from ._merge import Results as Results, load as load, merge_results as merge_results
from ._runner import (
    WorkerFailed as WorkerFailed,
    resume as resume,
    run_chunk as run_chunk,
    run_experiment as run_experiment,
)
from ._radius_search import radius_search as radius_search
from ._sampling import Plan as Plan, make_plan as make_plan
from ._schema import ExperimentConfig as ExperimentConfig
from ..results._store import pending_chunks as pending_chunks, read_summary as read_summary
from ..report._report import report as report
from ..simulation._sharding import batch_sharding as batch_sharding, shard_batch as shard_batch, sharded_vmap as sharded_vmap

run = run_experiment


def validate(config_or_path, overrides=(), *, controller=None, trajectory=None) -> ExperimentConfig:
    """Load and check a config (``ConfigError`` names every problem's key path); runs nothing.
    ``controller`` / ``trajectory``: a class or factory defined in Python, checked like a user
    file's (see ``run``)."""
    return load_config(config_or_path, overrides, controller=controller, trajectory=trajectory)
