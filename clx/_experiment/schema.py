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
    trajectory: {name: str, module: file.py, <its fields, e.g. amplitude: [...]>}   [the system's default]
                name: a registered trajectory, or with ``module`` the class / factory in that file;
                a field given as a distribution ({uniform: [...]}, ...) is drawn per run
    controller: {name: str (clx._registry.CONTROLLERS), module: file.py, gains: {<gain>: value}}
                gain keys are the controller class's fields; a value is a number, a list
                (vector gain), a list of lists (matrix gain), a distribution or a grid; with
                ``module``, ``name`` is the user's class / factory in that file (see
                ``user_sections.py``; a Python object can take its place: ``load_config(...,
                controller=MyLaw)``)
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
from typing import Annotated, Any

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PrivateAttr

from .._registry import CONTROLLERS, DEFAULT_TRAJECTORY, TRAJECTORIES, make_system
from .._stack import Refresh, Stack
from .sampled import Sampled, SampledGain, SampledInput, SampledParam, as_array, as_number, parse_sampled, plain_data
from . import user_sections


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)


class SystemConfig(BaseModel):
    """``name`` (registered, or the attribute of ``module``) plus keyword overrides of the system."""

    model_config = ConfigDict(extra="allow")
    name: str | None = None
    module: str | None = None

    @property
    def overrides(self) -> dict:
        return dict(self.model_extra or {})


class TrajectoryConfig(BaseModel):
    model_config = ConfigDict(extra="allow")
    name: str | None = None
    module: str | None = None

    @property
    def overrides(self) -> dict:
        return dict(self.model_extra or {})


class ControllerConfig(_Strict):
    name: str
    module: str | None = None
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
        if count != int(count) or count < 1:
            raise ValueError(f"linspace N must be a whole number >= 1, got {arg[2]!r}")
        times = np.linspace(start, stop, int(count))
        value = LinspaceTimes(linspace=(start, stop, int(count)))
    elif isinstance(raw, (list, tuple)):
        times = as_array(list(raw), "stack.times")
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


class ExperimentConfig(_Strict):
    name: str = Field(min_length=1)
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
    # A law / trajectory given as a Python object (a notebook cell) instead of a file or a name.
    _controller_object: Any = PrivateAttr(default=None)
    _trajectory_object: Any = PrivateAttr(default=None)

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
        return int(np.prod(self.grid_shape, dtype=int))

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
        return user_sections.controller_factory(self)

    def build_system(self):
        return make_system(name=self.system.name, module=self.system.module, **_to_arrays(self.system.overrides))

    def trajectory_spec(self) -> tuple[str, dict]:
        if self.trajectory.name is not None:
            return self.trajectory.name, self.trajectory.overrides
        name, kwargs = DEFAULT_TRAJECTORY[self.system.name]
        return name, {**kwargs, **self.trajectory.overrides}

    def trajectory_factory(self):
        return user_sections.trajectory_factory(self, self.trajectory_spec()[0])

    def trajectory_params(self) -> tuple[dict, dict[str, Sampled]]:
        """The trajectory's ``(fixed parameters, parameters sampled per run)``."""
        return user_sections.split_trajectory_params(self.trajectory_spec()[1])

    def build_trajectory(self):
        """The nominal trajectory (a sampled parameter at ``user_sections.representative``)."""
        fixed, sampled = self.trajectory_params()
        params = {**fixed, **{k: user_sections.representative(s) for k, s in sampled.items()}}
        return self.trajectory_factory()(**_to_arrays(params))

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
        if self.trajectory.module is not None:
            d["trajectory"]["module"] = self.trajectory.module
        if d["controller"].get("module") is None:
            d["controller"].pop("module", None)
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


def _to_arrays(kwargs: dict) -> dict:
    return {k: (np.asarray(v, float) if isinstance(v, (list, tuple)) else v) for k, v in kwargs.items()}


def _default_gains(cls) -> dict:
    out = {}
    for f in gain_fields(cls):
        if f.default is not dataclasses.MISSING and np.asarray(f.default).dtype.kind in "biuf":  # numbers only
            out[f.name] = plain_data(np.asarray(f.default).tolist())
    return out


def gain_fields(cls) -> list[dataclasses.Field]:
    """The controller's gain fields: its dataclass fields but ``model`` (a baseline's structure)."""
    return [f for f in dataclasses.fields(cls) if f.name != "model"]

