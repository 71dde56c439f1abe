"""``python -m clx._distributed CONFIG OUT --coordinator HOST:PORT --num-processes N --process-id K``:
one process of an experiment shared by several (hosts), coordinated by ``jax.distributed``
(see ``clx._experiment.distributed``; from Python: ``clx.experiments.run_distributed``)."""

from __future__ import annotations

import argparse
import os
import sys

from ._experiment.distributed import __doc__ as _DOC, run_distributed


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m clx._distributed", description=_DOC.split("\n\n")[0])
    p.add_argument("config", help="experiment YAML")
    p.add_argument("out", help="shared results folder")
    p.add_argument("--coordinator", required=True, help="host:port of process 0's coordinator")
    p.add_argument("--num-processes", type=int, required=True)
    p.add_argument("--process-id", type=int, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (value read as YAML); repeatable")
    p.add_argument("--no-shard", action="store_true", help="one device per process")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    out = run_distributed(a.config, a.out, coordinator_address=a.coordinator, num_processes=a.num_processes,
                          process_id=a.process_id, overrides=a.overrides, progress=not a.quiet, shard=not a.no_shard)
    print(os.fspath(out))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
