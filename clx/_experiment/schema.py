"""The config schema: pydantic v2 models, what they derive (grid, chunks) and build (system, stack).

Every section forbids unknown keys. An invalid config is refused, before any work starts, with a
``ConfigError`` that lists each problem as ``dotted.path: what is wrong; what is allowed``.

Schema (defaults in brackets)::

    name: str                                  required; names the default output folder
    description: str                           [""]
    seed: int >= 0                             [0]
    n_samples: int > 0                         required; samples PER GRID POINT
    chunk_size: int > 0                        [min(1024, total samples)]
    t1: float > 0                              required (seconds)
    system:     {name: str, module: file.py, <overrides of the system, e.g. theta: [...]>}
                name: a registered system (clx._registry.SYSTEMS), or with ``module`` the class /
                factory defined in that Python file (path relative to the config file)
    trajectory: {name: str, <its fields, e.g. amplitude: [...]>}   [the system's default]
    controller: {name: str (clx._registry.CONTROLLERS), gains: {<gain>: value}}
                gain keys are the controller class's fields; a value is a number, a list
                (vector gain), a list of lists (matrix gain), a distribution or a grid
    stack:      {times: [t1, ..., tN] | {linspace: [start, stop, N]}, refresh: null | {period: T}}
    sampling:   q0 [0.0], theta ["nominal"], theta_hat0 [0.0], dq0 [0.0],
                violate_assumption1: bool [false]  (needed to give a non-zero dq0)
    solver:     {rtol [1e-6], atol [1e-8], max_steps [100000], divergence_bound [1e6]}
    output:     {n_save [101], n_trajectories [8], hist_bins [240], hist_range [[-14, 6]],
                 plots [true]}
    success:    {e_final [0.01], theta_tilde_final [null]}   a sample succeeds when its status
                is ok and its final errors are at most these (null: not required)


Sampled values: see ``sampled.py``. Sweeps: the grid is the outer product of all grid axes (in
config order: controller gains, then sampling entries); ``n_samples`` runs at every grid point,
with the same random inputs at every grid point (common random numbers).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import re
from typing import Annotated, Any

import numpy as np
import yaml
from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from .._registry import CONTROLLERS, DEFAULT_TRAJECTORY, TRAJECTORIES, make_system
from .._stack import Refresh, Stack
from .sampled import Sampled, SampledGain, SampledInput, SampledParam, as_array, as_number, parse_sampled, plain_data


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)


class SystemConfig(BaseModel):
    """``name`` (registered, or the attribute of ``module``) plus keyword overrides of the system."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    name: str | None = None
    module: str | None = None

    @property
    def overrides(self) -> dict:
        return dict(self.model_extra or {})


class TrajectoryConfig(BaseModel):
    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    name: str | None = None

    @property
    def overrides(self) -> dict:
        return dict(self.model_extra or {})


class ControllerConfig(_Strict):
    name: str
    gains: dict[str, SampledGain] = Field(default_factory=dict)


class LinspaceTimes(_Strict):
    linspace: tuple[float, float, int]


class RefreshConfig(_Strict):
    period: float = Field(gt=0)


def _parse_times(raw):
    """``[t1, ..., tN]`` or ``{linspace: [start, stop, N]}``, positive and strictly increasing."""
    form = "a list of instants [t1, ..., tN] or {linspace: [start, stop, N]}"
    if isinstance(raw, LinspaceTimes):
        return raw
    if isinstance(raw, dict):
        if set(raw) != {"linspace"}:
            raise ValueError(f"unknown form with keys {sorted(map(str, raw))}; allowed: {form}")
        arg = raw["linspace"]
        if not isinstance(arg, (list, tuple)) or len(arg) != 3:
            raise ValueError(f"linspace takes [start, stop, N], got {arg!r}")
        start, stop = as_number(arg[0], "linspace start"), as_number(arg[1], "linspace stop")
        count = as_number(arg[2], "linspace N")
        if not (np.isfinite(start) and np.isfinite(stop)):
            raise ValueError(f"linspace start and stop must be finite, got {arg!r}")
        if count != int(count) or count < 1:
            raise ValueError(f"linspace N must be a whole number >= 1, got {arg[2]!r}")
        times = np.linspace(start, stop, int(count))
        value = LinspaceTimes(linspace=(start, stop, int(count)))
    elif isinstance(raw, (list, tuple)):
        times = as_array(list(raw), "each instant")
        if times.ndim != 1:
            raise ValueError(f"must be a flat list of instants, got {raw!r}")
        value = [float(t) for t in times]
    else:
        raise ValueError(f"got {raw!r}; allowed: {form}")
    if not np.all(times > 0):
        raise ValueError(f"instants must be > 0 (tau_f(0) = Y_df(0) = 0 carry no information), got {times.tolist()}")
    if not np.all(np.diff(times) > 0):
        raise ValueError(f"instants must be strictly increasing, got {times.tolist()}")
    return value


class StackConfig(_Strict):
    times: Annotated[Any, BeforeValidator(_parse_times)] = Field(
        default_factory=lambda: LinspaceTimes(linspace=(0.5, 5.0, 20))
    )
    refresh: RefreshConfig | None = None

    def time_values(self) -> np.ndarray:
        if isinstance(self.times, LinspaceTimes):
            a, b, n = self.times.linspace
            return np.linspace(a, b, n)
        return np.asarray(self.times, float)


class SamplingConfig(_Strict):
    q0: SampledInput = Field(default_factory=lambda: parse_sampled(0.0, relative=False))
    theta: SampledParam = Field(default_factory=lambda: parse_sampled("nominal", relative=True))
    theta_hat0: SampledParam = Field(default_factory=lambda: parse_sampled(0.0, relative=True))
    dq0: SampledInput = Field(default_factory=lambda: parse_sampled(0.0, relative=False))
    violate_assumption1: bool = False

    def entries(self) -> dict[str, Sampled]:
        return {"q0": self.q0, "theta": self.theta, "theta_hat0": self.theta_hat0, "dq0": self.dq0}


class SolverConfig(_Strict):
    rtol: float = Field(1e-6, gt=0)
    atol: float = Field(1e-8, gt=0)
    max_steps: int = Field(100_000, gt=0)
    divergence_bound: float = Field(1e6, gt=0)


class OutputConfig(_Strict):
    n_save: int = Field(101, ge=3, description="save times on [0, t1] (rate fits, envelopes)")
    n_trajectories: int = Field(8, ge=0, description="full trajectories kept of the first samples")
    hist_bins: int = Field(240, ge=4)
    hist_range: tuple[float, float] = (-14.0, 6.0)
    plots: bool = True


class SuccessConfig(_Strict):
    e_final: float | None = Field(1e-2, gt=0)
    theta_tilde_final: float | None = Field(None, gt=0)


def _check_name(name: str) -> str:
    """A name is one folder name under the runs folder: no path separators, no ``..``."""
    if not SAFE_NAME.fullmatch(name):
        raise ValueError(f"{name!r} is not a plain folder name; allowed: letters, digits, '-', '_' and '.', not "
                         "starting with '.' (it names runs/<name>-<time>; use --out to write elsewhere)")
    return name


SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")


class ExperimentConfig(_Strict):
    name: Annotated[str, AfterValidator(_check_name)] = Field(min_length=1)
    description: str = ""
    seed: int = Field(0, ge=0)
    n_samples: int = Field(gt=0)
    chunk_size: int | None = Field(None, gt=0)
    t1: float = Field(gt=0)
    system: SystemConfig
    trajectory: TrajectoryConfig = Field(default_factory=TrajectoryConfig)
    controller: ControllerConfig
    stack: StackConfig = Field(default_factory=StackConfig)
    sampling: SamplingConfig = Field(default_factory=SamplingConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)
    success: SuccessConfig = Field(default_factory=SuccessConfig)

    # ---- derived -------------------------------------------------------------------------

    def grid_axes(self) -> list[tuple[str, Sampled]]:
        """Sweep axes ``(dotted path, Sampled)`` in outer-product order."""
        axes = [(f"controller.gains.{k}", v) for k, v in self.controller.gains.items() if v.is_grid]
        axes += [(f"sampling.{k}", v) for k, v in self.sampling.entries().items() if v.is_grid]
        return axes

    @property
    def grid_shape(self) -> tuple[int, ...]:
        return tuple(len(v.params) for _, v in self.grid_axes())

    @property
    def n_grid(self) -> int:
        return math.prod(self.grid_shape)  # a Python int: no int64 overflow for absurd grids

    @property
    def n_total(self) -> int:
        return self.n_grid * self.n_samples

    @property
    def resolved_chunk_size(self) -> int:
        return self.chunk_size if self.chunk_size is not None else min(1024, self.n_total)

    @property
    def n_chunks(self) -> int:
        return -(-self.n_total // self.resolved_chunk_size)

    def controller_class(self):
        return CONTROLLERS[self.controller.name]

    def build_system(self):
        return make_system(name=self.system.name, module=self.system.module, **_to_arrays(self.system.overrides))

    def trajectory_spec(self) -> tuple[str, dict]:
        if self.trajectory.name is not None:
            return self.trajectory.name, self.trajectory.overrides
        name, kwargs = DEFAULT_TRAJECTORY[self.system.name]
        return name, {**kwargs, **self.trajectory.overrides}

    def build_trajectory(self):
        name, kwargs = self.trajectory_spec()
        return TRAJECTORIES[name](**_to_arrays(kwargs))

    def build_stack(self):
        refresh = None if self.stack.refresh is None else Refresh(period=self.stack.refresh.period)
        return Stack(times=self.stack.time_values(), refresh=refresh)

    def fixed_gains(self) -> dict[str, np.ndarray]:
        return {k: v.params[0] for k, v in self.controller.gains.items() if v.kind == "fixed"}

    def to_dict(self) -> dict:
        """The resolved config: plain YAML-able data with defaults filled in (gains included)."""
        d = self.model_dump(mode="python")
        d = plain_data(d)
        if isinstance(self.stack.times, LinspaceTimes):
            d["stack"]["times"] = {"linspace": list(self.stack.times.linspace)}
        else:
            d["stack"]["times"] = [float(t) for t in self.stack.times]
        name, kwargs = self.trajectory_spec()
        d["trajectory"] = {"name": name, **plain_data(kwargs)}
        d["system"] = {k: v for k, v in d["system"].items() if v is not None}
        d["chunk_size"] = self.resolved_chunk_size
        try:
            d["controller"]["gains"] = {**_default_gains(self.controller_class()), **d["controller"]["gains"]}
        except Exception:  # a controller without introspectable defaults: keep what was given
            pass
        return d

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=100)

    def fingerprint(self) -> str:
        """Hash of everything that determines the results (the resolved config)."""
        d = self.to_dict()
        d.pop("description", None)
        d["output"].pop("plots", None)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def user_files(self) -> dict[str, dict]:
        """The content of every user file the config names (any section's ``module:`` key, e.g.
        ``system.module``): dotted key -> ``{path, sha256}`` (sha256 None: the file is missing).
        A resume refuses a folder whose files' content changed (``store.prepare_folder``)."""
        return user_file_digests(self.model_dump(mode="python"))


def user_file_digests(tree, prefix: str = "") -> dict[str, dict]:
    out = {}
    if isinstance(tree, dict):
        for key, value in tree.items():
            path = f"{prefix}{key}"
            if key == "module" and isinstance(value, str):
                f = pathlib.Path(value)
                digest = hashlib.sha256(f.read_bytes()).hexdigest() if f.is_file() else None
                out[path] = dict(path=str(f), sha256=digest)
            elif isinstance(value, dict):
                out.update(user_file_digests(value, path + "."))
    return out


def _to_arrays(kwargs: dict) -> dict:
    return {k: (np.asarray(v, float) if isinstance(v, (list, tuple)) else v) for k, v in kwargs.items()}


def _default_gains(cls) -> dict:
    out = {}
    for f in gain_fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = plain_data(np.asarray(f.default).tolist())
    return out


def gain_fields(cls) -> list[dataclasses.Field]:
    """The controller's gain fields: its dataclass fields but ``model`` (a baseline's structure)."""
    return [f for f in dataclasses.fields(cls) if f.name != "model"]

