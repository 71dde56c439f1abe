"""The config schema: pydantic v2 models, what they derive (grid, chunks) and build (system, stack).

Every section forbids unknown keys. An invalid config is refused, before any work starts, with a
``ConfigError`` that lists each problem as ``dotted.path: what is wrong; what is allowed``.

Schema (defaults in brackets)::

    name: str                                  required; names the default output folder
    description: str                           [""]
    seed: int >= 0                             [0]
    n_samples: int > 0                         required; samples PER GRID POINT, or
               {accuracy: eps, confidence: 1 - delta}  the Chernoff/Hoeffding count
                                               ceil(ln(2/delta) / (2 eps^2)) (clx.stats.chernoff_sample_size);
                                               the resolved config records the count as n_samples
                                               and the request as n_samples_request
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
    solver:     {method [auto] (auto | tsit5 | kencarp5 | kencarp5_arm | kencarp4 | etdrk4),
                 rtol [1e-6], atol [1e-8], max_steps [100000], divergence_bound [1e6]}
    output:     {n_save [101], n_trajectories [8], hist_bins [240], hist_range [[-14, 6]],
                 plots [true]}
    success:    {e_final [0.01], theta_tilde_final [null]}   a sample succeeds when its status
                is ok and its final errors are at most these (null: not required)
    perturbation: null | {noise_rms [0], noise_cutoff [30], disturbance_max [0],
                disturbance_cutoff [5], coulomb [0], coulomb_eps [0.05], drift [0],
                drift_omega [0.1], num_tones [16]}   robustness inputs (``clx.PerturbationLevels``,
                SPEC section 7); each level a sampled scalar (a number, a distribution or a grid,
                not normal); absent: the exact loop. Waveforms drawn per sample from its key.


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
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, PrivateAttr,
                      ValidationInfo, model_validator)

from .._registry import CONTROLLERS, DEFAULT_TRAJECTORY, TRAJECTORIES, make_system
from .._stack import Refresh, Stack
from .._stats import chernoff_sample_size
from .sampled import Sampled, SampledGain, SampledInput, SampledParam, as_array, as_number, parse_sampled, plain_data
from . import user_sections


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False)


class _NamedSection(BaseModel):
    """A section naming a built-in or a ``module`` file's class/factory, plus keyword overrides."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    name: str | None = None
    module: str | None = None

    @property
    def overrides(self) -> dict:
        return dict(self.model_extra or {})


class SystemConfig(_NamedSection):
    """``name`` (registered, or the attribute of ``module``) plus keyword overrides of the system."""


class TrajectoryConfig(_NamedSection):
    """``name`` (registered, or the attribute of ``module``) plus the trajectory's parameters."""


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
    method: Literal["auto", "tsit5", "kencarp5", "kencarp5_arm", "kencarp4", "etdrk4"] = "auto"  # clx.SOLVERS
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


class SampleSizeRequest(_Strict):
    """``n_samples: {accuracy, confidence}``: enough runs that the empirical success fraction is
    within ``accuracy`` of the true probability with probability ``>= confidence``."""

    accuracy: float = Field(gt=0, lt=1)
    confidence: float = Field(gt=0, lt=1)

    @property
    def count(self) -> int:
        return chernoff_sample_size(self.accuracy, self.confidence)


_REQUEST_FORM = "a whole number > 0, or {accuracy: eps, confidence: 1 - delta} with both strictly between 0 and 1"


def _request_problem(raw: dict) -> str | None:
    if set(raw) != {"accuracy", "confidence"}:
        return f"got keys {sorted(map(str, raw))}; allowed: {_REQUEST_FORM}"
    for key in ("accuracy", "confidence"):
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
            return f"{key} must be a number strictly between 0 and 1, got {v!r}; allowed: {_REQUEST_FORM}"
    return None


def _resolve_n_samples(raw):
    """A sample-size request resolves to its Chernoff/Hoeffding count; anything else is left to
    the ``int > 0`` check."""
    if isinstance(raw, dict):
        problem = _request_problem(raw)
        if problem:
            raise ValueError(problem)
        return chernoff_sample_size(raw["accuracy"], raw["confidence"])
    return raw


PERTURBATION_LEVELS = ("noise_rms", "noise_cutoff", "disturbance_max", "disturbance_cutoff", "coulomb", "coulomb_eps",
                       "drift", "drift_omega")


def _parse_level(raw, info: ValidationInfo):
    """A scalar sampled level (not ``normal``) whose every possible value obeys
    ``clx.PerturbationLevels``' rule for that level."""
    from .._perturbation import check_level

    value = parse_sampled(raw, relative=False, normal=False, what="a perturbation level")
    if value.shape() != ():
        raise ValueError(f"must be a scalar level, got shape {value.shape()}")
    for v in value.support():
        check_level(info.field_name, float(v))
    return value


SampledLevel = Annotated[Any, BeforeValidator(_parse_level),
                         PlainSerializer(lambda s: s.raw if isinstance(s, Sampled) else s, return_type=Any)]


def _level_default(value: float):
    return Field(default_factory=lambda: parse_sampled(value, relative=False), validate_default=False)


class PerturbationConfig(_Strict):
    """Robustness inputs (SPEC section 7): ``clx.PerturbationLevels``' fields, each a sampled scalar
    (defaults: all off); ``num_tones``: sinusoids per joint of the noise and disturbance waveforms."""

    noise_rms: SampledLevel = _level_default(0.0)
    noise_cutoff: SampledLevel = _level_default(30.0)
    disturbance_max: SampledLevel = _level_default(0.0)
    disturbance_cutoff: SampledLevel = _level_default(5.0)
    coulomb: SampledLevel = _level_default(0.0)
    coulomb_eps: SampledLevel = _level_default(0.05)
    drift: SampledLevel = _level_default(0.0)
    drift_omega: SampledLevel = _level_default(0.1)
    num_tones: int = Field(16, ge=1, le=256)


def perturbation_entries(perturbation) -> dict[str, Sampled]:
    """The levels of a ``perturbation`` section, by name (empty when there is none)."""
    if perturbation is None:
        return {}
    return {name: getattr(perturbation, name) for name in PERTURBATION_LEVELS}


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
    n_samples: Annotated[int, BeforeValidator(_resolve_n_samples)] = Field(gt=0)
    n_samples_request: SampleSizeRequest | None = None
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
    perturbation: PerturbationConfig | None = None

    @model_validator(mode="before")
    @classmethod
    def _record_request(cls, data):
        """Keep a valid ``n_samples: {accuracy, confidence}`` as ``n_samples_request``."""
        if isinstance(data, dict) and isinstance(data.get("n_samples"), dict) and "n_samples_request" not in data:
            if _request_problem(data["n_samples"]) is None:
                data = {**data, "n_samples_request": dict(data["n_samples"])}
        return data

    @model_validator(mode="after")
    def _request_matches(self):
        if self.n_samples_request is not None and self.n_samples != self.n_samples_request.count:
            raise ValueError(
                f"n_samples_request: accuracy {self.n_samples_request.accuracy:g}, confidence "
                f"{self.n_samples_request.confidence:g} needs n_samples = {self.n_samples_request.count}, but n_samples "
                f"is {self.n_samples}; give one of them (drop n_samples_request to run another count)")
        return self

    # ---- derived -------------------------------------------------------------------------

    def grid_axes(self) -> list[tuple[str, Sampled]]:
        """Sweep axes ``(dotted path, Sampled)`` in outer-product order."""
        axes = [(f"controller.gains.{k}", v) for k, v in self.controller.gains.items() if v.is_grid]
        axes += [(f"sampling.{k}", v) for k, v in self.sampling.entries().items() if v.is_grid]
        axes += [(f"perturbation.{k}", v) for k, v in perturbation_entries(self.perturbation).items() if v.is_grid]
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
        if d.get("n_samples_request") is None:
            d.pop("n_samples_request", None)
        if d.get("perturbation", 0) is None:
            d.pop("perturbation")  # no section: the exact loop, and the fingerprint of a config without it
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
        d.pop("n_samples_request", None)  # the count it resolved to is n_samples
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
        if f.default is not dataclasses.MISSING and np.asarray(f.default).dtype.kind in "biuf":  # numbers only
            out[f.name] = plain_data(np.asarray(f.default).tolist())
    return out


def gain_fields(cls) -> list[dataclasses.Field]:
    """The controller's gain fields: its dataclass fields but ``model`` (a baseline's structure)."""
    return [f for f in dataclasses.fields(cls) if f.name != "model"]

