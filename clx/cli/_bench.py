"""``clx bench``: run the benchmarks of a source checkout (benchmarks/bench.py).

The benchmark runs in a fresh Python process: it splits the host into one XLA device per core
(``XLA_FLAGS``) before jax starts, which this process (whose jax is loaded) can no longer do."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import click


@click.command(context_settings=dict(ignore_unknown_options=True, allow_extra_args=True, help_option_names=[]))
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def bench_command(args):
    """Run the benchmarks: `clx bench` writes benchmarks/RESULTS.md, results.json and scaling.png;
    `clx bench --quick` is a smoke test; `clx bench million --n N` runs the chunked 10^6 job;
    `clx bench --help` lists the options (all passed to `python -m benchmarks.bench`)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    if not (root / "benchmarks" / "bench.py").exists():
        raise click.ClickException(f"benchmarks/bench.py not found next to {root / 'clx'}: needs a source checkout")
    sys.exit(subprocess.call([sys.executable, "-m", "benchmarks.bench", *args], cwd=root))
