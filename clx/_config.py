"""Experiment configs: YAML (safe loader only) validated by pydantic v2 models.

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
    solver:     {method [tsit5] (tsit5 | kencarp5 | kencarp4 | etdrk4), rtol [1e-6], atol [1e-8],
                 max_steps [100000], divergence_bound [1e6]}
    output:     {n_save [101], n_trajectories [8], hist_bins [240], hist_range [[-14, 6]],
                 plots [true]}
    success:    {e_final [0.01], theta_tilde_final [null]}   a sample succeeds when its status
                is ok and its final errors are at most these (null: not required)

A *sampled value* (``sampling.*`` and gains) is one of::

    3.0 | [1.0, 2.0]                 fixed (a number is broadcast to every entry)
    {uniform: [low, high]}           low <= high; low/high numbers or per-entry lists
    {log_uniform: [low, high]}       0 < low <= high
    {normal: [mean, std]}            std >= 0 (not for gains: it could draw a negative gain)
    {relative_uniform: r}            nominal * (1 + U(-r, r)), 0 <= r < 1 (theta, theta_hat0)
    {relative_normal: s}             nominal * (1 + s N(0, 1)), s >= 0   (theta, theta_hat0)
    {choice: [v1, v2, ...]}          uniformly one of the values
    {grid: [v1, v2, ...]}            a sweep axis: every value is run (n_samples each)
    nominal                          the system's theta (theta, theta_hat0)

Entries of a vector input are drawn independently. Sweeps: the grid is the outer product of all
grid axes (in config order: controller gains, then sampling entries); ``n_samples`` runs at
every grid point, with the same random inputs at every grid point (common random numbers).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import inspect
import json
import pathlib
import types
import typing
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer

__all__ = ["ConfigError", "ExperimentConfig", "Sampled", "load_config", "parse_overrides"]


class ConfigError(ValueError):
    """An invalid experiment config. ``problems``: list of ``(dotted_path, message)``."""

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        head = f"invalid config {source}" if source else "invalid config"
        lines = [f"  {path or '<top>'}: {msg}" for path, msg in self.problems]
        super().__init__(head + ":\n" + "\n".join(lines))


# ----------------------------------------------------------------------------------------------
# Sampled values
# ----------------------------------------------------------------------------------------------

RANDOM_KINDS = ("uniform", "log_uniform", "normal", "relative_uniform", "relative_normal", "choice")
ALL_KINDS = RANDOM_KINDS + ("grid",)
_FORMS = (
    "a number, a list, 'nominal' (theta, theta_hat0 only), or one of {uniform: [low, high]}, "
    "{log_uniform: [low, high]}, {normal: [mean, std]}, {relative_uniform: r}, {relative_normal: s}, "
    "{choice: [v1, ...]}, {grid: [v1, ...]}"
)


@dataclasses.dataclass(frozen=True, eq=False)
class Sampled:
    """A parsed sampled value. ``kind``: ``fixed``, ``nominal``, ``grid`` or a distribution name;
    ``params``: numpy arrays (for ``choice``/``grid``: one array per value); ``raw``: YAML form."""

    kind: str
    params: tuple
    raw: Any

    @property
    def is_random(self) -> bool:
        return self.kind in RANDOM_KINDS

    @property
    def is_grid(self) -> bool:
        return self.kind == "grid"

    @property
    def is_fixed(self) -> bool:
        return self.kind in ("fixed", "nominal")

    @property
    def is_relative(self) -> bool:
        return self.kind in ("relative_uniform", "relative_normal", "nominal")

    def shape(self) -> tuple[int, ...]:
        """Broadcast shape of its parameters / values (``()`` for scalar)."""
        if self.kind == "nominal":
            return ()
        return np.broadcast_shapes(*(np.shape(p) for p in self.params))

    def support(self) -> list[np.ndarray]:
        """Values that bound what it can produce (for sign/rank checks of gains)."""
        if self.kind in ("fixed",):
            return [self.params[0]]
        if self.kind in ("uniform", "log_uniform"):
            return [self.params[0], self.params[1]]
        if self.kind in ("choice", "grid"):
            return list(self.params)
        return []

    def __eq__(self, other):
        return isinstance(other, Sampled) and json.dumps(_plain(self.raw)) == json.dumps(_plain(other.raw))

    def __hash__(self):
        return hash(json.dumps(_plain(self.raw)))


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def _number(x, what: str) -> float:
    if isinstance(x, bool) or x is None:
        raise ValueError(f"{what} must be a number, got {x!r}")
    if isinstance(x, str):
        try:
            return float(x)  # YAML 1.1 reads 1e-6 (no dot) as a string
        except ValueError:
            raise ValueError(f"{what} must be a number, got {x!r}") from None
    if isinstance(x, (int, float, np.integer, np.floating)):
        return float(x)
    raise ValueError(f"{what} must be a number, got {type(x).__name__} {x!r}")


def _array(x, what: str) -> np.ndarray:
    """A number, a list of numbers or a list of lists of numbers, as a finite float array."""
    if isinstance(x, (list, tuple)):
        if len(x) == 0:
            raise ValueError(f"{what} must not be an empty list")
        rows = [_array(v, what) for v in x]
        if any(r.shape != rows[0].shape for r in rows):
            raise ValueError(f"{what} is a ragged list: {x!r}")
        if rows[0].ndim >= 2:
            raise ValueError(f"{what} nests too deep (at most a matrix): {x!r}")
        out = np.stack(rows)
    else:
        out = np.asarray(_number(x, what), float)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what} must be finite, got {x!r}")
    return out


def _pair(x, kind: str) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(x, dict):
        keys = {"uniform": ("low", "high"), "log_uniform": ("low", "high"), "normal": ("mean", "std")}[kind]
        if set(x) != set(keys):
            raise ValueError(f"{kind} takes [{keys[0]}, {keys[1]}] or {{{keys[0]}: .., {keys[1]}: ..}}, got {x!r}")
        x = [x[keys[0]], x[keys[1]]]
    if not isinstance(x, (list, tuple)) or len(x) != 2:
        raise ValueError(f"{kind} takes a list of two entries, got {x!r}")
    a, b = _array(x[0], kind), _array(x[1], kind)
    try:
        np.broadcast_shapes(a.shape, b.shape)
    except ValueError:
        raise ValueError(f"{kind}: the two entries have incompatible shapes {a.shape} and {b.shape}") from None
    return a, b


def parse_sampled(raw, *, relative: bool, normal: bool = True, what: str = "value") -> Sampled:
    """Parse one sampled value (see the module docstring)."""
    if isinstance(raw, Sampled):
        return raw
    if isinstance(raw, str) and raw.strip() == "nominal":
        if not relative:
            raise ValueError("'nominal' is only for theta and theta_hat0 (which have a nominal value)")
        return Sampled("nominal", (), "nominal")
    if not isinstance(raw, dict):
        try:
            return Sampled("fixed", (_array(raw, "a fixed value"),), _plain(raw))
        except ValueError as err:
            raise ValueError(f"{err}; allowed: {_FORMS}") from None
    if len(raw) != 1:
        raise ValueError(f"a distribution is a mapping with exactly one key, got keys {sorted(map(str, raw))}; allowed: {_FORMS}")
    (kind, arg), = raw.items()
    if kind not in ALL_KINDS:
        raise ValueError(f"unknown distribution {kind!r}; allowed: {', '.join(ALL_KINDS)}")
    if kind in ("uniform", "log_uniform"):
        low, high = _pair(arg, kind)
        if np.any(low > high):
            raise ValueError(f"impossible range for {kind}: low {low.tolist()} > high {high.tolist()}; need low <= high")
        if kind == "log_uniform" and np.any(low <= 0):
            raise ValueError(f"log_uniform needs 0 < low, got low {low.tolist()}")
        params = (low, high)
    elif kind == "normal":
        if not normal:
            raise ValueError(f"normal is not allowed for {what} (its unbounded support could draw a negative "
                             "gain); use uniform, log_uniform, choice or grid")
        mean, std = _pair(arg, kind)
        if np.any(std < 0):
            raise ValueError(f"normal needs std >= 0, got {std.tolist()}")
        params = (mean, std)
    elif kind in ("relative_uniform", "relative_normal"):
        if not relative:
            raise ValueError(f"{kind} is relative to a nominal value; only theta and theta_hat0 have one")
        r = _array(arg, kind)
        if r.ndim > 1:
            raise ValueError(f"{kind} takes a number or a per-entry list, got {arg!r}")
        if kind == "relative_uniform" and np.any((r < 0) | (r >= 1)):
            raise ValueError(f"relative_uniform needs 0 <= r < 1 (r >= 1 could give a zero or negative parameter), got {r.tolist()}")
        if kind == "relative_normal" and np.any(r < 0):
            raise ValueError(f"relative_normal needs s >= 0, got {r.tolist()}")
        params = (r,)
    else:  # choice, grid
        if not isinstance(arg, (list, tuple)) or len(arg) == 0:
            raise ValueError(f"{kind} takes a non-empty list of values, got {arg!r}")
        values = [_array(v, f"{kind} value") for v in arg]
        if any(v.shape != values[0].shape for v in values):
            raise ValueError(f"{kind} values must all have the same shape, got {[v.shape for v in values]}")
        params = tuple(values)
    return Sampled(kind, params, {kind: _plain(arg)})


def _sampled_type(relative: bool, normal: bool = True, what: str = "value"):
    return Annotated[
        Any,
        BeforeValidator(lambda v: parse_sampled(v, relative=relative, normal=normal, what=what)),
        PlainSerializer(lambda s: s.raw if isinstance(s, Sampled) else s, return_type=Any),
    ]


SampledInput = _sampled_type(relative=False)
SampledParam = _sampled_type(relative=True)
SampledGain = _sampled_type(relative=False, normal=False, what="a gain")


# ----------------------------------------------------------------------------------------------
# Models
# ----------------------------------------------------------------------------------------------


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
        start, stop = _number(arg[0], "linspace start"), _number(arg[1], "linspace stop")
        count = _number(arg[2], "linspace N")
        if count != int(count) or count < 1:
            raise ValueError(f"linspace N must be a whole number >= 1, got {arg[2]!r}")
        times = np.linspace(start, stop, int(count))
        value = LinspaceTimes(linspace=(start, stop, int(count)))
    elif isinstance(raw, (list, tuple)):
        times = _array(list(raw), "stack.times")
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
    method: Literal["tsit5", "kencarp5", "kencarp4", "etdrk4"] = "tsit5"  # clx.SOLVERS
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
        from ._registry import CONTROLLERS

        return CONTROLLERS[self.controller.name]

    def build_system(self):
        from ._registry import make_system

        return make_system(name=self.system.name, module=self.system.module, **_to_arrays(self.system.overrides))

    def trajectory_spec(self) -> tuple[str, dict]:
        from ._registry import DEFAULT_TRAJECTORY

        if self.trajectory.name is not None:
            return self.trajectory.name, self.trajectory.overrides
        name, kwargs = DEFAULT_TRAJECTORY[self.system.name]
        return name, {**kwargs, **self.trajectory.overrides}

    def build_trajectory(self):
        from ._registry import TRAJECTORIES

        name, kwargs = self.trajectory_spec()
        return TRAJECTORIES[name](**_to_arrays(kwargs))

    def build_stack(self):
        from ._stack import Refresh, Stack

        refresh = None if self.stack.refresh is None else Refresh(period=self.stack.refresh.period)
        return Stack(times=self.stack.time_values(), refresh=refresh)

    def fixed_gains(self) -> dict[str, np.ndarray]:
        return {k: v.params[0] for k, v in self.controller.gains.items() if v.kind == "fixed"}

    def to_dict(self) -> dict:
        """The resolved config: plain YAML-able data with defaults filled in (gains included)."""
        d = self.model_dump(mode="python")
        d = _plain(d)
        if isinstance(self.stack.times, LinspaceTimes):
            d["stack"]["times"] = {"linspace": list(self.stack.times.linspace)}
        else:
            d["stack"]["times"] = [float(t) for t in self.stack.times]
        name, kwargs = self.trajectory_spec()
        d["trajectory"] = {"name": name, **_plain(kwargs)}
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
        if f.default is not dataclasses.MISSING:
            out[f.name] = _plain(np.asarray(f.default).tolist())
    return out


def gain_fields(cls) -> list[dataclasses.Field]:
    """The controller's gain fields: its dataclass fields but ``model`` (a baseline's structure)."""
    return [f for f in dataclasses.fields(cls) if f.name != "model"]


# ----------------------------------------------------------------------------------------------
# Loading, overrides, error formatting
# ----------------------------------------------------------------------------------------------


class _UniqueKeyLoader(yaml.SafeLoader):
    """Safe loader that refuses duplicate keys (PyYAML silently keeps the last one)."""


def _construct_mapping(loader, node, deep=False):
    mapping = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def read_yaml(text: str, source: str = "<string>"):
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as err:
        raise ConfigError([("", f"not valid YAML: {err}")], source) from None


def parse_overrides(overrides) -> list[tuple[str, Any]]:
    """``["a.b=value", ...]`` (value read as YAML) or ``[(path, value), ...]``."""
    out = []
    for item in overrides or ():
        if isinstance(item, str):
            if "=" not in item:
                raise ConfigError([("", f"override {item!r} must look like dotted.key=value")])
            key, text = item.split("=", 1)
            value = read_yaml(text, f"--set {item}") if text.strip() else None
        else:
            key, value = item
        key = key.strip()
        if not key or any(not part for part in key.split(".")):
            raise ConfigError([("", f"override key {key!r} is not a dotted path")])
        out.append((key, value))
    return out


def apply_overrides(raw: dict, overrides) -> dict:
    raw = copy.deepcopy(raw)
    for key, value in parse_overrides(overrides):
        parts = key.split(".")
        node = raw
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ConfigError([(".".join(parts[: i + 1]), f"is {child!r}, not a section; cannot set {key}")])
            node = child
        node[parts[-1]] = value
    return raw


def _unwrap_models(annotation) -> list[type[BaseModel]]:
    out = []
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        for a in typing.get_args(annotation):
            out += _unwrap_models(a)
    elif origin is Annotated:
        out += _unwrap_models(typing.get_args(annotation)[0])
    elif inspect.isclass(annotation) and issubclass(annotation, BaseModel):
        out.append(annotation)
    return out


def _allowed_keys(loc: tuple) -> list[str] | None:
    """Field names of the model at ``loc`` (the parent of a forbidden extra key)."""
    models = [ExperimentConfig]
    for part in loc:
        nxt = []
        for m in models:
            if isinstance(part, str) and part in m.model_fields:
                nxt += _unwrap_models(m.model_fields[part].annotation)
        if not nxt:
            return None
        models = nxt
    return sorted(models[0].model_fields) if models else None


def _format_pydantic(err: pydantic.ValidationError) -> list[tuple[str, str]]:
    problems = []
    for e in err.errors():
        loc = tuple(e["loc"])
        # pydantic adds the union member name (e.g. "list[float]", "LinspaceTimes") to the loc
        path_parts = [str(p) for p in loc if not (isinstance(p, str) and (p[:1].isupper() or "[" in p))]
        path = ".".join(path_parts)
        kind = e["type"]
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        if kind == "extra_forbidden":
            allowed = _allowed_keys(tuple(p for p in loc[:-1] if isinstance(p, str)))
            msg = "unknown key" + (f"; allowed: {', '.join(allowed)}" if allowed else "")
        elif kind == "missing":
            msg = "required key is missing"
        elif kind not in ("value_error", "assertion_error"):
            msg = f"{msg} (got {e.get('input')!r})"
        problems.append((path, msg))
    # a union (stack.times) reports each member's failure; keep one message per path and kind
    seen, unique = set(), []
    for p in problems:
        if p not in seen:
            seen.add(p)
            unique.append(p)
    return unique


def load_config(path_or_dict, overrides=(), *, base_dir=None) -> ExperimentConfig:
    """Read (safe YAML loader), override (``"a.b=value"``), validate and check a config.

    ``path_or_dict``: a YAML file path, a mapping, or an ``ExperimentConfig`` (re-checked with the
    overrides applied). Relative ``system.module`` paths are resolved against the config file's
    folder (``base_dir`` or the current directory for a mapping). Raises ``ConfigError``.
    """
    source = None
    if isinstance(path_or_dict, ExperimentConfig):
        raw = path_or_dict.to_dict()
        base = pathlib.Path(base_dir or ".")
    elif isinstance(path_or_dict, dict):
        raw = copy.deepcopy(path_or_dict)
        base = pathlib.Path(base_dir or ".")
    else:
        p = pathlib.Path(path_or_dict)
        source = str(p)
        if not p.is_file():
            raise ConfigError([("", f"config file {str(p)!r} does not exist")], source)
        raw = read_yaml(p.read_text(), source)
        base = pathlib.Path(base_dir) if base_dir else p.resolve().parent
    if not isinstance(raw, dict):
        raise ConfigError([("", f"a config is a mapping of sections, got {type(raw).__name__}")], source)
    try:
        raw = apply_overrides(raw, overrides)
    except ConfigError as err:
        raise ConfigError(err.problems, source) from None
    if isinstance(raw.get("system"), dict) and raw["system"].get("module"):
        module = pathlib.Path(str(raw["system"]["module"])).expanduser()
        raw["system"]["module"] = str(module if module.is_absolute() else (base / module).resolve())
    try:
        config = ExperimentConfig.model_validate(raw)
    except pydantic.ValidationError as err:
        problems = _format_pydantic(err)
        # report the remaining problems too: check the config without the offending keys
        pruned = copy.deepcopy(raw)
        for e in err.errors():
            _delete(pruned, [p for p in e["loc"] if isinstance(p, str) and not (p[:1].isupper() or "[" in p)])
        try:
            rest = check_semantics(ExperimentConfig.model_validate(pruned))
        except Exception:  # noqa: BLE001 (still broken: the first problems are enough)
            rest = []
        seen = {path for path, _ in problems}
        problems += [(path, msg) for path, msg in rest if not any(path.startswith(s) for s in seen)]
        raise ConfigError(problems, source) from None
    problems = check_semantics(config)
    if problems:
        raise ConfigError(problems, source)
    return config


def _delete(raw: dict, path: list[str]) -> None:
    node = raw
    for part in path[:-1]:
        node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            return
    if isinstance(node, dict) and path:
        node.pop(path[-1], None)


# ----------------------------------------------------------------------------------------------
# Checks that need the registry (names, shapes, signs)
# ----------------------------------------------------------------------------------------------


def _accepted_kwargs(factory) -> set[str] | None:
    """Keyword arguments a class or factory accepts (None: anything, it takes ``**kwargs``)."""
    if inspect.isclass(factory) and dataclasses.is_dataclass(factory):
        return {f.name for f in dataclasses.fields(factory) if f.init}
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values()):
        return None
    return {k for k, p in sig.parameters.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def _err_text(err: Exception) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__


def check_semantics(config: ExperimentConfig) -> list[tuple[str, str]]:
    """Everything pydantic cannot know: registered names, keys of the chosen classes, shapes
    against the plant's ``n`` and ``p``, signs of gains over their whole support."""
    from ._registry import CONTROLLERS, DEFAULT_TRAJECTORY, SYSTEMS, TRAJECTORIES, load_from_file

    problems: list[tuple[str, str]] = []

    # --- system
    sc = config.system
    if sc.module is None:
        if sc.name is None:
            problems.append(("system.name", f"required; known systems: {', '.join(sorted(SYSTEMS))} "
                                            "(or give module: path/to/file.py)"))
            return problems
        if sc.name not in SYSTEMS:
            problems.append(("system.name", f"unknown system {sc.name!r}; allowed: {', '.join(sorted(SYSTEMS))}"))
            return problems
        factory = SYSTEMS[sc.name]
    else:
        try:
            factory = load_from_file(sc.module, sc.name or "make_system")
        except Exception as err:  # noqa: BLE001 (a user's file may raise anything)
            problems.append(("system.module", _err_text(err)))
            return problems
    accepted = _accepted_kwargs(factory)
    if accepted is not None:
        for key in sc.overrides:
            if key not in accepted:
                problems.append((f"system.{key}", f"unknown key for system {sc.name!r}; allowed: "
                                                  f"{', '.join(['module', 'name'] + sorted(accepted))}"))
    if problems:
        return problems
    try:
        system = config.build_system()
    except Exception as err:  # noqa: BLE001
        problems.append(("system", _err_text(err)))
        return problems
    n, p = system.n, system.p

    # --- trajectory
    tc = config.trajectory
    if tc.name is None and sc.name not in DEFAULT_TRAJECTORY:
        problems.append(("trajectory.name", f"required: system {sc.name!r} has no default trajectory; "
                                            f"allowed: {', '.join(sorted(TRAJECTORIES))}"))
    elif tc.name is not None and tc.name not in TRAJECTORIES:
        problems.append(("trajectory.name", f"unknown trajectory {tc.name!r}; allowed: {', '.join(sorted(TRAJECTORIES))}"))
    else:
        name, _ = config.trajectory_spec()
        accepted = _accepted_kwargs(TRAJECTORIES[name])
        bad = [k for k in tc.overrides if accepted is not None and k not in accepted]
        for key in bad:
            problems.append((f"trajectory.{key}", f"unknown key for trajectory {name!r}; allowed: "
                                                  f"{', '.join(['name'] + sorted(accepted))}"))
        if not bad:
            try:
                traj = config.build_trajectory()
                qd = np.asarray(traj.position(0.0))
                if qd.shape != (n,):
                    problems.append(("trajectory", f"gives {qd.shape[0] if qd.ndim else 1} joints, the system has n={n}"))
            except Exception as err:  # noqa: BLE001
                problems.append(("trajectory", _err_text(err)))

    # --- controller
    cc = config.controller
    if cc.name not in CONTROLLERS:
        problems.append(("controller.name", f"unknown controller {cc.name!r}; allowed: {', '.join(sorted(CONTROLLERS))}"))
    else:
        cls = CONTROLLERS[cc.name]
        allowed = [f.name for f in gain_fields(cls)]
        extra = {"model": system} if getattr(cls, "needs_model", False) else {}
        for key, value in cc.gains.items():
            path = f"controller.gains.{key}"
            if key not in allowed:
                problems.append((path, f"unknown gain for controller {cc.name!r}; allowed: {', '.join(sorted(allowed))}"))
                continue
            for v in value.support():
                try:
                    ctrl = cls(**extra, **{key: v})
                    ctrl.check_dims(n, p)
                except (TypeError, ValueError) as err:
                    problems.append((path, _err_text(err)))
                    break
        if not problems:
            try:
                ctrl = cls(**extra, **config.fixed_gains())
                ctrl.check_dims(n, p)
            except (TypeError, ValueError) as err:
                problems.append(("controller.gains", _err_text(err)))

    # --- stack
    times = config.stack.time_values()
    try:
        config.build_stack()
    except (TypeError, ValueError) as err:
        problems.append(("stack.refresh.period" if config.stack.refresh is not None else "stack", _err_text(err)))
    if times[0] >= config.t1:
        problems.append(("stack.times", f"no recording instant before t1={config.t1} (the first is {times[0]})"))

    # --- sampling
    dims = {"q0": n, "dq0": n, "theta": p, "theta_hat0": p}
    for key, value in config.sampling.entries().items():
        shape = value.shape()
        if shape not in ((), (dims[key],)):
            what = "joints" if key in ("q0", "dq0") else "parameters"
            problems.append((f"sampling.{key}", f"has shape {shape}; expected a number or {dims[key]} entries "
                                                f"(the system has {dims[key]} {what})"))
    if key_nonzero(config.sampling.dq0) and not config.sampling.violate_assumption1:
        problems.append(("sampling.dq0", "q'(0) != 0 violates Assumption 1; set sampling.violate_assumption1: true "
                                         "to run it deliberately (the summary labels such samples)"))
    if config.sampling.violate_assumption1 and not key_nonzero(config.sampling.dq0):
        problems.append(("sampling.violate_assumption1", "is true but sampling.dq0 is zero: give the dq0 to apply"))

    # --- output
    lo, hi = config.output.hist_range
    if not lo < hi:
        problems.append(("output.hist_range", f"impossible range [{lo}, {hi}]: need low < high (log10 units)"))
    return problems


def key_nonzero(value: Sampled) -> bool:
    """Whether a sampled value can be non-zero."""
    if value.kind == "fixed":
        return bool(np.any(value.params[0] != 0))
    if value.kind in ("choice", "grid"):
        return any(np.any(v != 0) for v in value.params)
    if value.kind in ("uniform", "log_uniform", "normal"):
        return bool(np.any(value.params[0] != 0) or np.any(value.params[1] != 0))
    return True
