"""The config schema: pydantic v2 models, what they derive (grid, chunks) and build (system, stack).

Every section forbids unknown keys. An invalid config is refused, before any work starts, with a
``ConfigError`` that lists each problem as ``dotted.path: what is wrong; what is allowed``.

Schema (defaults in brackets)::

    name: str                                  required; names the default output folder
    description: str                           [""]
    seed: int in [0, 2^63 - 1]                 [0] (jax.random.PRNGKey's int64)
    n_samples: int > 0                         required; samples PER GRID POINT, or
               {accuracy: eps, confidence: 1 - delta}  the Chernoff/Hoeffding count
                                               ceil(ln(2/delta) / (2 eps^2)) (clx.stats.chernoff_sample_size);
                                               the resolved config records the count as n_samples
                                               and the request as n_samples_request
    chunk_size: int > 0                        [1024], capped at the total samples (grid points x n_samples)
    t1: float > 0                              required (seconds)
    system:     {name: str, module: file.py, <overrides of the system, e.g. theta: [...]>}
                name: a registered system (clx.experiments._registry.SYSTEMS), or with ``module`` the class /
                factory defined in that Python file (path relative to the config file); an override
                given as a distribution (m2: {relative_uniform: 0.2}, relative to the factory's default)
                is drawn per run, and the run's theta is the factory's (``plant_params.py``)
    trajectory: {name: str, module: file.py, <its fields, e.g. amplitude: [...]>}   [the system's default]
                name: a registered trajectory, or with ``module`` the class / factory in that file;
                a field given as a distribution ({uniform: [...]}, ...) is drawn per run
    controller: {name: str (clx.experiments._registry.CONTROLLERS), module: file.py, gains: {<gain>: value}}
                gain keys are the controller class's fields; a value is a number, a list
                (vector gain), a list of lists (matrix gain), a distribution or a grid; with
                ``module``, ``name`` is the user's class / factory in that file (see
                ``user_sections.py``; a Python object can take its place: ``load_config(...,
                controller=MyLaw)``)
    stack:      {times: [t1, ..., tN] | {linspace: [start, stop, N]}, refresh: null | {period: T},
                 policy: null | {name: fixed_instants | singular_value_max | threshold_novelty | sliding_window,
                 <its parameters>}, capacity: null | int >= 1}   with an online policy, times are the
                 candidate instants and capacity the stack's slots (clx.stacks' policies; the summary
                 gets stack_count and stack_t_<slot>)
    sampling:   q0 [0.0], theta ["nominal"], theta_hat0 [0.0], dq0 [0.0],
                violate_assumption1: bool [false]  (needed to give a non-zero dq0),
                q0_relative_to_desired: bool [false]  (q(0) = q_d(0) + the q0 draw; the q0_* columns
                hold q(0)),
                shell: null | {e0: radius, theta_tilde0: null | radius}  initial errors on spheres
                |e(0)| = e0, |theta_tilde(0)| = theta_tilde0, directions uniform (``shells.py``);
                each radius a sampled scalar >= 0 (a grid sweeps shells); replaces q0 (and theta_hat0)
    solver:     {method [auto] (auto | tsit5 | kencarp5 | kencarp5_arm | kencarp4 | etdrk4 | rodas5 | rodas5p | euler),
                 rtol [1e-6], atol [1e-8], max_steps [100000], divergence_bound [1e6],
                 lockstep [false] (every run of a chunk takes the chunk's steps: see clx.simulate),
                 dt0 [null] (euler: the constant step, required; the stack's instants, t1 and the
                 save times t1 k / (n_save - 1) must be multiples of it; adaptive methods: the first step)}
    output:     {n_save [101], n_trajectories [8], hist_bins [240], hist_range [[-14, 6]],
                 plots [true]}
    success:    {e_final [0.01], theta_tilde_final [null], attraction [null]}   a sample succeeds when
                its status is ok and its final errors are at most these (null: not required);
                attraction: {ball: > 0, settle_time [t1 / 2]} adds the region's criterion, per run
                (columns attracted, e_tail_max: ok and |e(t)| <= ball for t >= settle_time)
    search:     null | {start [0.25], r_max [16], bisections [4], threshold [0.95], confidence [0.95],
                criterion [attracted] (attracted | success)}   the radius search of ``clx search``
                (needs sampling.shell; n_samples runs per probe, at least clx.stats.smallest_clearing_batch)
    actuator:   null | {torque_limit: number | [per joint]}   saturated torque, clip(tau, -l, l);
                absent: unlimited (the loop bit for bit as before)
    perturbation: null | {noise_rms [0], noise_cutoff [30], disturbance_max [0],
                disturbance_cutoff [5], coulomb [0], coulomb_eps [0.05], drift [0],
                drift_omega [0.1], num_tones [16]}   robustness inputs (``clx.PerturbationLevels``,
                SPEC section 7); each level a sampled scalar (a number, a distribution or a grid,
                not normal); absent: the exact loop. Waveforms drawn per sample from its key.
    report:     null | {experiment: rates | baseline | semiglobal | stack | robustness,
                 claim: thm1 | thm2 | thm3 | null, label: str | null, in_hypotheses: bool | null,
                 variable: str | null}   the folder's role among the paper's experiments
                 (``clx.report._roles``); absent: a user's folder, reported in a section of its own
    claim:      null | {kind: exponential | asymptotic | ultimately_bounded | parameter_convergence,
                 rate (exponential, 1/s), bound (ultimately_bounded, rad), statement: str}
                 a user's own claim, judged by the report (``clx.report._verdicts_user``); not with ``report``
    extends:    a config file (path relative to this one) whose keys this file's keys override
                (``_extends.py``); the resolved config records the merged keys, never ``extends``

``report``, ``claim`` and ``description`` do not change the results: they are outside the fingerprint.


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
from pydantic import AfterValidator, BeforeValidator, Field, PrivateAttr, model_validator

from ._plant_params import nominal_value, split_system_params
from ._registry import DEFAULT_TRAJECTORY, make_system
from ..stacks._stack import Refresh, Stack
from ._report_sections import ClaimSection, ReportSection
from ._sampled import Sampled, plain_data
from ._sections import (ActuatorConfig, ControllerConfig, LinspaceTimes, OutputConfig, PerturbationConfig, SampleSizeRequest,
                       SamplingConfig, SearchConfig, SolverConfig, StackConfig, Strict, SuccessConfig, SystemConfig, TrajectoryConfig,
                       not_a_bool, perturbation_entries, request_problem, resolve_n_samples)
from ._shells import shell_entries
from . import _user_sections as user_sections


def _check_name(name: str) -> str:
    """A name is one folder name under the runs folder: no path separators, no ``..``."""
    if not SAFE_NAME.fullmatch(name):
        raise ValueError(f"{name!r} is not a plain folder name; allowed: letters, digits, '-', '_' and '.', not "
                         "starting with '.' (it names runs/<name>-<time>; use --out to write elsewhere)")
    return name


SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]*")
MAX_SEED = 2**63 - 1  # jax.random.PRNGKey takes an int64


class ExperimentConfig(Strict):
    name: Annotated[str, AfterValidator(_check_name)] = Field(min_length=1)
    description: str = ""
    seed: Annotated[int, BeforeValidator(not_a_bool)] = Field(0, ge=0, le=MAX_SEED)
    n_samples: Annotated[int, BeforeValidator(resolve_n_samples)] = Field(gt=0)
    n_samples_request: SampleSizeRequest | None = None
    chunk_size: Annotated[int | None, BeforeValidator(not_a_bool)] = Field(None, gt=0)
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
    # The folder its relative ``module:`` paths were resolved against (recorded in plan.json:
    # a resume imports only files inside it unless told otherwise).
    _config_dir: str | None = PrivateAttr(default=None)
    perturbation: PerturbationConfig | None = None
    actuator: ActuatorConfig | None = None
    search: SearchConfig | None = None
    report: ReportSection | None = None
    claim: ClaimSection | None = None

    @model_validator(mode="before")
    @classmethod
    def _record_request(cls, data):
        """Keep a valid ``n_samples: {accuracy, confidence}`` as ``n_samples_request``."""
        if isinstance(data, dict) and isinstance(data.get("n_samples"), dict) and "n_samples_request" not in data:
            if request_problem(data["n_samples"]) is None:
                data = {**data, "n_samples_request": dict(data["n_samples"])}
        return data

    @property
    def settle_time(self) -> float | None:
        """``success.attraction.settle_time`` resolved (``t1 / 2`` when not given); None without it."""
        a = self.success.attraction
        return None if a is None else (a.settle_time if a.settle_time is not None else 0.5 * self.t1)

    @model_validator(mode="after")
    def _one_kind_of_claim(self):
        if self.report is not None and self.claim is not None:
            raise ValueError("both report: and claim: given: a folder placed among the paper's experiments "
                             "(report:) is judged on the paper's claims, a user's own claim (claim:) is for a folder "
                             "without a report: section; give one of them")
        return self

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
        axes += [(f"sampling.shell.{k}", v) for k, v in shell_entries(self.sampling.shell).items() if v.is_grid]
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
        """``chunk_size`` (default 1024), at most the run's samples: a larger chunk would only
        simulate padding."""
        return min(self.chunk_size if self.chunk_size is not None else 1024, self.n_total)

    @property
    def n_chunks(self) -> int:
        return -(-self.n_total // self.resolved_chunk_size)

    def controller_class(self):
        return user_sections.controller_factory(self)

    def system_factory(self):
        return user_sections.load_system_factory(self.system.name, self.system.module)

    def system_params(self) -> tuple[dict, dict[str, Sampled], dict]:
        """The system factory's ``(fixed arguments, arguments drawn per run, their defaults)``."""
        return split_system_params(self.system.overrides, self.system_factory())

    def build_system(self):
        """The nominal plant (a drawn argument at its default or ``plant_params.nominal_value``)."""
        fixed, sampled, nominal = self.system_params()
        if not sampled:
            return make_system(name=self.system.name, module=self.system.module, **_to_arrays(self.system.overrides))
        args = {**_to_arrays(fixed), **{k: nominal_value(s, nominal.get(k)) for k, s in sampled.items()}}
        return self.system_factory()(**args)  # the factory that builds each run's theta (PlantArguments)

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
        return Stack(times=self.stack.time_values(), refresh=refresh, policy=self.stack.build_policy(),
                     capacity=self.stack.capacity)

    def report_records(self) -> dict:
        """``report`` and ``claim`` as recorded in a results folder's manifest (absent: None)."""
        return {key: (None if getattr(self, key) is None else
                      {k: v for k, v in getattr(self, key).model_dump().items() if v is not None and v != ""})
                for key in ("report", "claim")}

    def fixed_gains(self) -> dict[str, np.ndarray]:
        return {k: v.params[0] for k, v in self.controller.gains.items() if v.kind == "fixed"}

    def to_dict(self, import_user_code: bool = True) -> dict:
        """The resolved config: plain YAML-able data with defaults filled in (gains included;
        ``import_user_code=False``: a user law's default gains are not looked up, as in a folder's
        recorded config.yaml, where they are already filled in)."""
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
        if d["sampling"].get("shell", 0) is None:
            d["sampling"].pop("shell")  # no shells: the config and fingerprint from before the option
        elif d["sampling"]["shell"].get("theta_tilde0", 0) is None:
            d["sampling"]["shell"].pop("theta_tilde0")
        if d.get("actuator", 0) is None:
            d.pop("actuator")  # unlimited actuators: the config and fingerprint from before the option
        if d.get("search", 0) is None:
            d.pop("search")
        if d["success"].get("attraction", 0) is None:
            d["success"].pop("attraction")
        if d.get("perturbation", 0) is None:
            d.pop("perturbation")  # no section: the exact loop, and the fingerprint of a config without it
        for key, value in self.report_records().items():
            if value is None:
                d.pop(key, None)
            else:
                d[key] = value
        if import_user_code or not user_sections.is_user_controller(self):
            try:
                d["controller"]["gains"] = {**_default_gains(self.controller_class()), **d["controller"]["gains"]}
            except Exception:  # a controller without introspectable defaults: keep what was given
                pass
        return d

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=100)

    def fingerprint(self, import_user_code: bool = True) -> str:
        """Hash of everything that determines the results (the resolved config; see ``to_dict``)."""
        d = self.to_dict(import_user_code)
        for key in ("description", "report", "claim"):  # words about the results, not inputs of them
            d.pop(key, None)
        d.pop("n_samples_request", None)  # the count it resolved to is n_samples
        d["output"].pop("plots", None)
        if not d["output"].get("lyapunov"):  # off: configs from before the option keep their hash
            d["output"].pop("lyapunov", None)
        for key in ("lockstep", "dt0"):  # at their defaults: configs from before the options keep their hash
            if not d["solver"].get(key):
                d["solver"].pop(key, None)
        for key in ("policy", "capacity"):  # absent: the fixed stack, and its fingerprint from before the options
            if d["stack"].get(key) is None:
                d["stack"].pop(key, None)
        if not d["sampling"].get("q0_relative_to_desired"):
            d["sampling"].pop("q0_relative_to_desired", None)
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
