"""Where an experiment's batch program spends its first wait: trace, lower and compile times, the
size of its StableHLO and its while loops, for one config (one process, one device):

    PYTHONPATH=. python -m benchmarks.compile_probe configs/default.yaml --set n_samples=8 --set chunk_size=8

The program is ``jax.jit(clx.experiments.batch_function(plan))`` for the config's first chunk, as
``clx run`` compiles it (without the persistent cache). ``--programs K`` builds K programs in the
one process, each with a chunk one run larger (new shapes, so nothing is reused but what a
process keeps between programs, as in a test run or a notebook). Times are wall and CPU seconds;
on a shared VM compare only runs made one after the other, interleaved."""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("config")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--programs", type=int, default=1)
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import clx.experiments as ex
    from benchmarks.machine import machine_info

    info = machine_info()
    print(f"{info['cpu']}, {info['cores']} cores, jax {info['versions']['jax']}; {args.config} {' '.join(args.overrides)}")
    chunk = ex.validate(args.config, args.overrides).chunk_size
    for k in range(args.programs):
        overrides = [*args.overrides, f"chunk_size={chunk + k}", f"n_samples={chunk + k}"]
        stages, text = probe(ex, args.config, overrides)
        print(f"  program {k + 1} (chunk {chunk + k}): " + ", ".join(
            f"{name} {w:.2f} s ({c:.2f} s CPU)" for name, (w, c) in stages.items()))
        print(f"    StableHLO {len(text) / 1e3:.0f} kB, {text.count('stablehlo.while')} while loops, "
              f"{text.count('func.func')} functions")


def probe(ex, config, overrides):
    import jax

    with tempfile.TemporaryDirectory() as folder:
        plan = ex.make_plan(ex.validate(config, overrides), folder)
        example = plan.sample_inputs(plan.chunk_indices(0)[0])
        fn = jax.jit(ex.batch_function(plan))
        stages = {}
        wall, cpu = time.perf_counter(), time.process_time()

        def lap(name):
            nonlocal wall, cpu
            stages[name] = (time.perf_counter() - wall, time.process_time() - cpu)
            wall, cpu = time.perf_counter(), time.process_time()

        traced = fn.trace(example)
        lap("trace")
        lowered = traced.lower()
        lap("lower")
        compiled = lowered.compile()
        lap("compile")
        jax.block_until_ready(compiled(example))
        lap("first call")
    return stages, lowered.as_text()


if __name__ == "__main__":
    main()
