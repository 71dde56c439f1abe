"""The config's sections below the top level (system, trajectory, controller, stack, sampling,
solver, output, success, sample-size request, perturbation): pydantic v2 models, each forbidding
unknown keys. ``schema.py`` assembles them into ``ExperimentConfig`` and documents the schema."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, ValidationInfo, model_validator

from ..simulation._solver_choice import SOLVERS
from ..stacks._policy import FixedInstants, SingularValueMax, SlidingWindow, ThresholdNovelty
from ..stats._confidence import chernoff_sample_size
from ._sampled import (Sampled, SampledGain, SampledInput, SampledParam, as_array, as_number, can_be_nonzero,
                       parse_sampled)


class Strict(BaseModel):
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


class ControllerConfig(Strict):
    name: str
    module: str | None = None
    gains: dict[str, SampledGain] = Field(default_factory=dict)


class LinspaceTimes(Strict):
    linspace: tuple[float, float, int]


class RefreshConfig(Strict):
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


POLICIES = {"fixed_instants": FixedInstants, "singular_value_max": SingularValueMax,
            "threshold_novelty": ThresholdNovelty, "sliding_window": SlidingWindow}


def _parse_policy(raw):
    """``{name: <policy>, <its parameters>}``; the parameters are the policy's fields."""
    if raw is None:
        return raw
    if not isinstance(raw, dict) or "name" not in raw:
        raise ValueError(f"got {raw!r}; allowed: {{name: {' | '.join(POLICIES)}, <its parameters>}}")
    name = raw["name"]
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; allowed: {', '.join(POLICIES)}")
    fields = [f.name for f in dataclasses.fields(POLICIES[name])]
    params = {k: v for k, v in raw.items() if k != "name"}
    for key, value in params.items():
        if key not in fields:
            raise ValueError(f"unknown parameter {key!r} of {name}; allowed: {', '.join(fields) or 'none'}")
        number = as_number(value, f"{name}.{key}")
        if not number >= 0:
            raise ValueError(f"{name}.{key} must be >= 0, got {value!r}")
    return {"name": name, **{k: as_number(v, k) for k, v in params.items()}}


class StackConfig(Strict):
    times: Annotated[Any, BeforeValidator(_parse_times)] = Field(
        default_factory=lambda: LinspaceTimes(linspace=(0.5, 5.0, 20))
    )
    refresh: RefreshConfig | None = None
    policy: Annotated[Any, BeforeValidator(_parse_policy)] = Field(
        None, description="a recording policy: times are then its candidate instants (clx.stacks)")
    capacity: int | None = Field(None, ge=1, description="slots of a stack with an online policy")

    def build_policy(self):
        if self.policy is None:
            return None
        params = {k: v for k, v in self.policy.items() if k != "name"}
        return POLICIES[self.policy["name"]](**params)

    def time_values(self) -> np.ndarray:
        if isinstance(self.times, LinspaceTimes):
            a, b, n = self.times.linspace
            return np.linspace(a, b, n)
        return np.asarray(self.times, float)


def _parse_radius(raw):
    """A shell radius: a sampled scalar (a number, a distribution but normal, a grid), never negative."""
    value = parse_sampled(raw, relative=False, normal=False, what="a shell radius")
    if value.shape() != ():
        raise ValueError(f"a shell radius is a scalar, got shape {value.shape()}")
    if any(float(v) < 0 for v in value.support()):
        raise ValueError(f"a shell radius must be >= 0, got {value.raw!r}")
    return value


SampledRadius = Annotated[Any, BeforeValidator(_parse_radius),
                          PlainSerializer(lambda s: s.raw if isinstance(s, Sampled) else s, return_type=Any)]


class ShellConfig(Strict):
    """``sampling.shell``: radii of the initial errors in the theorem's coordinates, directions
    uniform on each sphere (``clx.experiments._shells``)."""

    e0: SampledRadius = Field(description="|e(0)|: q(0) = q_d(0) - e0 u, u uniform on the unit sphere")
    theta_tilde0: SampledRadius | None = Field(
        None, description="|theta_tilde(0)|: theta_hat(0) = theta - theta_tilde0 v (null: sampling.theta_hat0)")


class SamplingConfig(Strict):
    q0: SampledInput = Field(default_factory=lambda: parse_sampled(0.0, relative=False))
    theta: SampledParam = Field(default_factory=lambda: parse_sampled("nominal", relative=True))
    theta_hat0: SampledParam = Field(default_factory=lambda: parse_sampled(0.0, relative=True))
    dq0: SampledInput = Field(default_factory=lambda: parse_sampled(0.0, relative=False))
    violate_assumption1: bool = False
    q0_relative_to_desired: bool = Field(False, description="q(0) = q_d(0) + the q0 draw")
    shell: ShellConfig | None = None

    @model_validator(mode="after")
    def _shell_owns_its_inputs(self):
        """With a shell the shell sets q(0) (and theta_hat(0) with theta_tilde0): no second source."""
        if self.shell is None:
            return self
        clash = [] if (self.q0.kind == "fixed" and not can_be_nonzero(self.q0)) else ["q0"]
        if self.q0_relative_to_desired:
            clash.append("q0_relative_to_desired")
        if self.shell.theta_tilde0 is not None and not (self.theta_hat0.kind == "fixed"
                                                        and not can_be_nonzero(self.theta_hat0)):
            clash.append("theta_hat0")
        if clash:
            raise ValueError(f"shell sets q(0){' and theta_hat(0)' if self.shell.theta_tilde0 is not None else ''}; "
                             f"leave {', '.join('sampling.' + c for c in clash)} out (at its default)")
        return self

    def entries(self) -> dict[str, Sampled]:
        return {"q0": self.q0, "theta": self.theta, "theta_hat0": self.theta_hat0, "dq0": self.dq0}


class SolverConfig(Strict):
    method: Literal[SOLVERS] = "auto"
    rtol: float = Field(1e-6, gt=0)
    atol: float = Field(1e-8, gt=0)
    max_steps: int = Field(100_000, gt=0)
    divergence_bound: float = Field(1e6, gt=0)
    lockstep: bool = Field(False, description="every run of a batch takes the batch's steps (clx.simulate)")
    dt0: float | None = Field(None, gt=0, description="the constant step of a fixed-step method (euler); the first "
                                                      "step of an adaptive one")


class OutputConfig(Strict):
    n_save: int = Field(101, ge=3, description="save times on [0, t1] (rate fits, envelopes)")
    n_trajectories: int = Field(8, ge=0, description="full trajectories kept of the first samples")
    hist_bins: int = Field(240, ge=4)
    hist_range: tuple[float, float] = (-14.0, 6.0)
    plots: bool = True
    lyapunov: bool = Field(False, description="the theorem's V(t) and the terms of dV/dt at the saved times "
                                                 "(laws with a `lyapunov` member; clx.simulation.LYAPUNOV_RULE)")


class AttractionConfig(Strict):
    """``success.attraction``: the region's criterion (``clx.simulation._attraction``): status ok and
    ``|e(t)| <= ball`` at every saved ``t >= settle_time`` (default ``t1 / 2``)."""

    ball: float = Field(gt=0, description="radius of the tracking ball (rad)")
    settle_time: float | None = Field(None, gt=0, description="from when the run must stay in the ball [t1 / 2]")


class SuccessConfig(Strict):
    e_final: float | None = Field(1e-2, gt=0)
    theta_tilde_final: float | None = Field(None, gt=0)
    attraction: AttractionConfig | None = None


class SearchConfig(Strict):
    """``search``: the radius search per grid point (``clx.experiments.radius_search``, ``clx search``):
    doubling from ``start`` up to ``r_max``, then ``bisections`` bisections; each probe runs
    ``n_samples`` shell samples at one ``|e(0)|`` and passes when the Clopper-Pearson lower bound
    of the ``criterion``'s success fraction (at ``confidence``) clears ``threshold``."""

    start: float = Field(0.25, gt=0, description="the first probe's |e(0)| (rad)")
    r_max: float = Field(16.0, gt=0, description="the largest |e(0)| probed (rad); a pass there is censored")
    bisections: int = Field(4, ge=0, le=30)
    threshold: float = Field(0.95, gt=0, le=1)
    confidence: float = Field(0.95, gt=0, lt=1)
    criterion: Literal["attracted", "success"] = Field(
        "attracted", description="attracted: success.attraction's ball; success: the config's final thresholds")


def _parse_limit(raw):
    """A torque limit: a number or one per joint, each finite and > 0."""
    value = as_array(raw, "torque_limit")
    if value.ndim > 1:
        raise ValueError(f"torque_limit is a number or one per joint, got {raw!r}")
    if not np.all(value > 0):
        raise ValueError(f"torque_limit must be > 0, got {value.tolist()}")
    return value.tolist()


class ActuatorConfig(Strict):
    """``actuator``: the actuators' limits (``clx.simulation._saturation``); absent: unlimited."""

    torque_limit: Annotated[Any, BeforeValidator(_parse_limit)] = Field(
        description="|tau_j| <= torque_limit_j (N m): a number or one per joint")


class SampleSizeRequest(Strict):
    """``n_samples: {accuracy, confidence}``: enough runs that the empirical success fraction is
    within ``accuracy`` of the true probability with probability ``>= confidence``."""

    accuracy: float = Field(gt=0, lt=1)
    confidence: float = Field(gt=0, lt=1)

    @property
    def count(self) -> int:
        return chernoff_sample_size(self.accuracy, self.confidence)


_REQUEST_FORM = "a whole number > 0, or {accuracy: eps, confidence: 1 - delta} with both strictly between 0 and 1"


def request_problem(raw: dict) -> str | None:
    if set(raw) != {"accuracy", "confidence"}:
        return f"got keys {sorted(map(str, raw))}; allowed: {_REQUEST_FORM}"
    for key in ("accuracy", "confidence"):
        v = raw[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
            return f"{key} must be a number strictly between 0 and 1, got {v!r}; allowed: {_REQUEST_FORM}"
    return None


def not_a_bool(raw):
    """A count or a seed given as ``true``/``false`` is refused (pydantic would read it as 1/0)."""
    if isinstance(raw, bool):
        raise ValueError(f"is {str(raw).lower()}, not a number")
    return raw


def resolve_n_samples(raw):
    """A sample-size request resolves to its Chernoff/Hoeffding count; anything else is left to
    the ``int > 0`` check."""
    not_a_bool(raw)
    if isinstance(raw, dict):
        problem = request_problem(raw)
        if problem:
            raise ValueError(problem)
        return chernoff_sample_size(raw["accuracy"], raw["confidence"])
    return raw


PERTURBATION_LEVELS = ("noise_rms", "noise_cutoff", "disturbance_max", "disturbance_cutoff", "coulomb", "coulomb_eps",
                       "drift", "drift_omega")


def _parse_level(raw, info: ValidationInfo):
    """A scalar sampled level (not ``normal``) whose every possible value obeys
    ``clx.PerturbationLevels``' rule for that level."""
    from ..simulation._perturbation import check_level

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


class PerturbationConfig(Strict):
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
