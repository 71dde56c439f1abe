"""Semantic checks of a parsed config: everything pydantic cannot know (registered names, keys of
the chosen classes, shapes against the plant's ``n`` and ``p``, signs of gains over their support)."""

from __future__ import annotations

import dataclasses
import inspect
import math
import warnings

import numpy as np

from ._registry import CONTROLLERS, DEFAULT_TRAJECTORY, SYSTEMS, TRAJECTORIES, load_from_file
from .._errors import ConfigWarning, short_repr
from ._plant_params import check_plant_arguments
from ._plants import check_plants
from ._sampled import can_be_nonzero
from ..simulation._simulate import check_step_grid
from ..simulation._solver_choice import FIXED_STEP_SOLVERS
from ..stacks._stack import schedule
from ._schema import ExperimentConfig, gain_fields
from . import _user_sections as U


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
    """The problems ``(dotted path, message)`` of ``config`` (empty: it can run)."""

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
    problems += nonfinite_values(sc.overrides, "system") + nonfinite_values(config.trajectory.overrides, "trajectory")
    if problems:
        return problems
    try:
        fixed_args, drawn_args, arg_defaults = config.system_params()
    except ValueError as err:
        path, _, message = str(err).partition(": ")
        return [(path, message)]
    try:
        system = config.build_system()
    except Exception as err:  # noqa: BLE001
        problems.append(("system", _err_text(err)))
        return problems
    n, p = system.n, system.p
    if drawn_args:
        if config.sampling.theta.kind != "nominal":
            problems.append(("sampling.theta", f"must be nominal when system arguments are drawn per run "
                                               f"({', '.join(drawn_args)}): each run's theta is then the factory's"))
        problems += check_plant_arguments(config.system_factory(), fixed_args, drawn_args, arg_defaults, system)
    problems += size_limits(config)

    # --- trajectory
    tc = config.trajectory
    traj = None
    user_traj = U.is_user_trajectory(config)
    try:
        traj_fixed, traj_sampled = config.trajectory_params()
    except ValueError as err:
        problems.append((str(err).split(":", 1)[0], str(err).split(": ", 1)[1]))
        traj_fixed, traj_sampled = None, {}
    if traj_fixed is None:
        pass
    elif user_traj and tc.name is None:
        problems.append(("trajectory.name", f"required with trajectory.module: the class or factory in {tc.module}"))
    elif user_traj:
        found, traj = U.check_user_trajectory_section(config, system, tc.name, traj_fixed, traj_sampled)
        problems += found
    elif tc.name is None and sc.name not in DEFAULT_TRAJECTORY:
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
        if not bad and traj_sampled:  # a built-in with parameters drawn per run: built traced, as in a batch
            found, traj = U.check_user_trajectory_section(config, system, name, traj_fixed, traj_sampled)
            problems += found
        elif not bad:
            try:
                traj = config.build_trajectory()
                qd = np.asarray(traj.position(0.0))
                if qd.shape != (n,):
                    problems.append(("trajectory", f"gives {qd.shape[0] if qd.ndim else 1} joints, the system has n={n}"))
            except Exception as err:  # noqa: BLE001
                problems.append(("trajectory", _err_text(err)))

    # --- controller
    cc = config.controller
    if U.is_user_controller(config):
        if traj is None and not problems:
            try:
                traj = config.build_trajectory()
            except Exception as err:  # noqa: BLE001
                problems.append(("trajectory", _err_text(err)))
        if traj is not None:
            problems += U.check_user_controller_section(config, system, traj)
    elif cc.name not in CONTROLLERS:
        problems.append(("controller.name", f"unknown controller {cc.name!r}; allowed: {', '.join(sorted(CONTROLLERS))} "
                                            "(or your own law: module: path/to/file.py, name: TheClass)"))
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
        path = ("stack.capacity" if "capacity" in str(err) else "stack.policy" if "online policy" in str(err)
                else "stack.refresh.period" if config.stack.refresh else "stack")
        problems.append((path, _err_text(err)))
    if times[0] >= config.t1:
        problems.append(("stack.times", f"no recording instant before t1={config.t1} (the first is {times[0]})"))
    else:
        warn_stack(times, config.t1, n, p)

    # --- sampling
    dims = {"q0": n, "dq0": n, "theta": p, "theta_hat0": p}
    for key, value in config.sampling.entries().items():
        shape = value.shape()
        if shape not in ((), (dims[key],)):
            what = "joints" if key in ("q0", "dq0") else "parameters"
            problems.append((f"sampling.{key}", f"has shape {shape}; expected a number or {dims[key]} entries "
                                                f"(the system has {dims[key]} {what})"))
    if can_be_nonzero(config.sampling.dq0) and not config.sampling.violate_assumption1:
        problems.append(("sampling.dq0", "q'(0) != 0 violates Assumption 1; set sampling.violate_assumption1: true "
                                         "to run it deliberately (the summary labels such samples)"))
    if config.sampling.violate_assumption1 and not can_be_nonzero(config.sampling.dq0):
        problems.append(("sampling.violate_assumption1", "is true but sampling.dq0 is zero: give the dq0 to apply"))

    if config.actuator is not None and np.shape(config.actuator.torque_limit) not in ((), (n,)):
        problems.append(("actuator.torque_limit", f"has {np.size(config.actuator.torque_limit)} entries; expected a "
                                                  f"number or {n} (one per joint)"))

    problems += search_problems(config)
    a = config.success.attraction
    if a is not None and a.settle_time is not None and not a.settle_time < config.t1:
        problems.append(("success.attraction.settle_time", f"{a.settle_time:g} must be < t1 = {config.t1:g} (the run "
                                                           "must be seen inside the ball)"))

    if not any(path.startswith(("sampling.theta", "system")) for path, _ in problems):
        problems += check_plants(system, config.sampling.theta)

    problems += _step_grid_problems(config)

    # --- output
    problems += _lyapunov_problems(config)
    lo, hi = config.output.hist_range
    if not lo < hi:
        problems.append(("output.hist_range", f"impossible range [{lo}, {hi}]: need low < high (log10 units)"))
    return problems


# the levels that move the loop away from the exact one (the cutoffs and frequencies only shape them)
_PERTURBING = ("noise_rms", "disturbance_max", "coulomb", "drift")


def _lyapunov_problems(config: ExperimentConfig) -> list[tuple[str, str]]:
    """``output.lyapunov`` needs a law that names its Lyapunov function, and the exact loop: the terms
    of dV/dt are those of the proof, which has no noise, disturbance, friction beyond the model or drift."""
    if not config.output.lyapunov:
        return []
    from ..controllers._controller import AbstractController

    problems = []
    cc = config.controller
    if cc.module is None and cc.name in CONTROLLERS:
        cls = CONTROLLERS[cc.name]
        if getattr(cls, "lyapunov", None) is AbstractController.lyapunov:
            named = sorted(k for k, c in CONTROLLERS.items() if getattr(c, "lyapunov", None) is not AbstractController.lyapunov)
            problems.append(("output.lyapunov", f"controller {cc.name!r} names no Lyapunov function (the optional "
                                                f"`lyapunov` member); laws that do: {', '.join(named)}"))
    if config.perturbation is not None and any(can_be_nonzero(getattr(config.perturbation, k)) for k in _PERTURBING):
        problems.append(("output.lyapunov", "needs the exact loop: the terms of dV/dt are the proof's, which has no "
                                            "noise, disturbance, unmodelled friction or drift (set those levels to 0)"))
    return problems


def search_problems(config: ExperimentConfig) -> list[tuple[str, str]]:
    """What a ``search`` section needs: shells, a criterion the runs measure, enough runs per probe."""
    sc = config.search
    if sc is None:
        return []
    from ..stats._radius_search import check_search

    problems = []
    if config.sampling.shell is None:
        problems.append(("sampling.shell", "required by search: the probes set |e(0)| on shells (give e0: any radius)"))
    elif config.sampling.shell.e0.is_grid:
        problems.append(("sampling.shell.e0", "must not be a grid with search: the search chooses the radii"))
    axes = [path for path, _ in config.grid_axes() if path != "sampling.shell.e0"]  # that one: its own message
    if len(axes) > 1:
        problems.append((axes[1], f"search sweeps one gain: the grid has {len(axes)} axes ({', '.join(axes)})"))
    if sc.criterion == "attracted" and config.success.attraction is None:
        problems.append(("success.attraction", "required by search.criterion attracted: give {ball: ...}"))
    try:
        check_search(start=sc.start, r_max=sc.r_max, n=config.n_samples, bisections=sc.bisections,
                     threshold=sc.threshold, confidence=sc.confidence)
    except ValueError as err:
        path = "n_samples" if "runs per probe" in str(err) else "search"
        problems.append((path, str(err)))
    return problems


def _step_grid_problems(config: ExperimentConfig) -> list[tuple[str, str]]:
    """A fixed-step method needs ``solver.dt0``, and every segment boundary on its grid."""
    if config.solver.method not in FIXED_STEP_SOLVERS:
        return []
    dt0 = config.solver.dt0
    if dt0 is None:
        return [("solver.dt0", f"required with solver.method {config.solver.method!r} (a fixed-step method): the "
                               "constant step in seconds, e.g. 0.005")]
    try:
        stack = config.build_stack()
        check_step_grid(dt0, schedule(stack, config.t1).boundaries(stack, config.t1),
                        np.linspace(0.0, config.t1, config.output.n_save))
    except ValueError as err:
        return [("solver.dt0", f"{err}; choose stack.times, t1 and output.n_save on the step grid")]
    return []


MAX_CHUNKS = 1_000_000  # files per results folder: 3 per chunk
MAX_SAMPLES = 2**62  # sample indices are int64


def size_limits(config: ExperimentConfig) -> list[tuple[str, str]]:
    """Counts beyond what a results folder holds (the disk needed is checked against the free
    space when the folder is prepared, ``store.prepare_folder``)."""
    total = config.n_grid * config.n_samples
    if total > MAX_SAMPLES:
        return [("n_samples", f"{config.n_samples} samples x {config.n_grid} grid points = {total:.3g} samples; "
                              f"at most 2^62 = {MAX_SAMPLES:.3g} (int64 sample indices)")]
    size = config.resolved_chunk_size
    chunks = -(-total // size)
    if chunks > MAX_CHUNKS:
        return [("n_samples", f"{total} samples in chunks of {size} make {chunks} chunks; at most {MAX_CHUNKS} "
                              f"(3 files each): raise chunk_size to at least {-(-total // MAX_CHUNKS)} or lower "
                              "n_samples")]
    return []


def nonfinite_values(tree, prefix: str) -> list[tuple[str, str]]:
    """The numbers in ``tree`` (overrides of a section) that are inf or nan."""
    out = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, (list, tuple)) else ()
    for key, value in items:
        path = f"{prefix}.{key}"
        if isinstance(value, float) and not math.isfinite(value):
            out.append((path, f"must be finite, got {value!r}"))
        elif isinstance(value, (dict, list, tuple)):
            found = nonfinite_values(value, path)
            if found and isinstance(tree, dict):
                out.append((path, f"must be finite, got {short_repr(value)}"))
            elif found:
                return found
    return out


def warn_stack(times: np.ndarray, t1: float, n: int, p: int) -> None:
    """Warn when stack instants fall after ``t1`` (never recorded), and when the recorded ones
    give fewer regressor rows (n per instant) than parameters: lambda_min_stack is then 0."""
    late = times[times > t1]
    recorded = int(np.sum(times <= t1))
    if late.size:
        warnings.warn(f"stack.times: {late.size} of {times.size} instants are after t1 = {t1} and are never recorded "
                      f"(first: {late[0]:.4g}); the stack measures only the {recorded} before t1", ConfigWarning,
                      stacklevel=3)
    if recorded * n < p:
        warnings.warn(f"stack.times: the {recorded} instants recorded before t1 = {t1} give {recorded * n} regressor "
                      f"rows (n = {n} each) for p = {p} parameters: the stack is rank-deficient and lambda_min_stack "
                      "is 0 by construction; add instants before t1", ConfigWarning, stacklevel=3)
