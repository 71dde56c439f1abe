"""The benchmark's machine record, peak-memory sampler and timer."""

from __future__ import annotations

import datetime
import os
import platform
import sys
import threading
import time


def machine_info() -> dict:
    import jax

    model = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import psutil

        mem_gib = psutil.virtual_memory().total / 2**30
    except Exception:
        mem_gib = None
    from importlib import metadata

    versions = {}
    for pkg in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "scipy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return dict(
        cpu=model, cores=os.cpu_count(), memory_gib=mem_gib, platform=platform.platform(),
        python=platform.python_version(), versions=versions, backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()], device_kind=jax.devices()[0].device_kind,
        date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        load_average=os.getloadavg() if hasattr(os, "getloadavg") else None,
    )


class PeakRSS:
    """Peak resident memory of this process while the block runs (sampled every 20 ms)."""

    def __enter__(self):
        import psutil

        self._proc = psutil.Process()
        self.peak = self._proc.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, self._proc.memory_info().rss)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._proc.memory_info().rss)

    @property
    def peak_mib(self) -> float:
        return self.peak / 2**20


def timed(fn, *args, repeats: int = 1):
    """Best wall time of ``repeats`` calls (results blocked on) and the last result."""
    import jax

    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, out


def say(*a):
    print(*a, file=sys.stderr, flush=True)
