"""Issue 27: the radius search R*(gain) for the three laws (and the thm1 law with saturated torque),
then the section and figure from the recorded folders (public API only).

    python experiments/run_region.py [OUT]          # default OUT: experiments/results/region

Writes OUT/<config name>/ (search.json, probes.csv, runs.parquet) per config, and OUT/REGION.md with
OUT/radius.png: R* per gain with its bracket, the theorem's radius, the verdict per law. A folder
that already holds a complete search.json is read, not searched again (delete it to rerun).
"""

import pathlib
import json
import sys
import time

import clx.experiments as ex
from clx.report import radius_section

CONFIGS = ("region_fsfb", "region_ofb_gradient", "region_ofb_composite", "region_fsfb_saturated")


def main(out="experiments/results/region"):
    out = pathlib.Path(out)
    root = pathlib.Path(__file__).resolve().parent.parent
    folders = []
    for name in CONFIGS:
        folder = out / name
        done = folder / "search.json"
        if not (done.exists() and json.loads(done.read_text()).get("complete", True)):  # an interrupted search reruns
            t0 = time.perf_counter()
            ex.radius_search(root / "configs" / f"{name}.yaml", folder)
            print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)
        folders.append(folder)
    text = radius_section(folders, out / "radius.png")
    (out / "REGION.md").write_text(text)
    print(text)


if __name__ == "__main__":
    ex.configure_xla_cpu()  # before the first computation starts jax's backend
    ex.split_host_devices()  # a probe's 72 runs split over one XLA device per core (CLX_HOST_DEVICES)
    main(*sys.argv[1:])
