"""A config's user code: ``controller: {module: my_law.py, name: MyLaw}`` and ``trajectory: {module:
my_traj.py, name: MyTraj}``, or the same given as Python objects (``clx.experiments.run(config,
out, controller=MyLaw)``), and the trajectory parameters a config samples per run.

Resolution: a ``module`` section names a Python file (made absolute against the config's folder
by ``loading.load_config``) and an attribute of it (a class or a factory); a Python object given to
``load_config`` takes the section's place; otherwise ``name`` is a built-in of ``clx.experiments._registry``.
A file is imported once per content change (keyed by path and modification time), so every call
resolves to the same class object.

Checks (``check_user_sections``) run ``clx.simulation._user_check.check_user_controller`` /
``check_user_trajectory`` on the user's code with the plant's shapes and the config's gains;
a ``UserCodeError`` (or a missing file or name) becomes a problem at ``controller.module`` /
``trajectory.module``; an unknown gain is a problem at ``controller.gains.<name>``.
"""

from __future__ import annotations

import hashlib
import os
import pathlib

import numpy as np

from ._registry import CONTROLLERS, TRAJECTORIES, load_from_file, system_factory
from ..simulation._user_check import UserCodeError, accepted_parameters, check_user_controller, check_user_trajectory, describe_source
from ._sampled import Sampled, parse_sampled
from .._caches import lru_cache

@lru_cache(maxsize=32)
def _load_version(resolved: str, stamp, name: str):
    return load_from_file(pathlib.Path(resolved), name)


def load_attribute(module: str, name: str):
    """Attribute ``name`` of the Python file ``module``, imported once per file version."""
    path = pathlib.Path(module)
    stamp = os.stat(path).st_mtime_ns if path.is_file() else None
    return _load_version(str(path.resolve()), stamp, name)


def is_user_controller(config) -> bool:
    return config.controller.module is not None or config._controller_object is not None


def is_user_trajectory(config) -> bool:
    return config.trajectory.module is not None or config._trajectory_object is not None


def load_system_factory(name: str | None, module: str | None):
    """The class or factory of the config's system (a file imported once per version)."""
    if module is not None:
        return load_attribute(module, name or "make_system")
    return system_factory(name, None)


def controller_factory(config):
    """The class or factory the config's controller is built with."""
    if config._controller_object is not None:
        return config._controller_object
    if config.controller.module is not None:
        return load_attribute(config.controller.module, config.controller.name)
    return CONTROLLERS[config.controller.name]


def trajectory_factory(config, name: str):
    """The class or factory of the config's trajectory (``name``: its resolved name)."""
    if config._trajectory_object is not None:
        return config._trajectory_object
    if config.trajectory.module is not None:
        return load_attribute(config.trajectory.module, name)
    return TRAJECTORIES[name]


def source_of(config, section: str) -> str:
    """``file.py:Name`` of a user section (for messages and the report)."""
    obj = config._controller_object if section == "controller" else config._trajectory_object
    if obj is not None:
        return describe_source(obj)
    cfg = getattr(config, section)
    return f"{cfg.module}:{cfg.name}"


# ---- sampled trajectory parameters -------------------------------------------------------------


def split_sampled_params(kwargs: dict, section: str, *, relative: bool, grid_hint: str) -> tuple[dict, dict[str, Sampled]]:
    """``(fixed, sampled)`` of a section's keyword arguments: a mapping value (``{uniform: [...]}``,
    ...) is drawn per run, anything else is fixed. Raises ``ValueError`` starting with
    ``<section>.<key>:`` for a bad form or a grid (``grid_hint`` says why and what to do)."""
    fixed, sampled = {}, {}
    for key, value in kwargs.items():
        if not isinstance(value, (dict, Sampled)):
            fixed[key] = value
            continue
        try:
            s = parse_sampled(value, relative=relative, what=f"{section}.{key}")
        except ValueError as err:
            raise ValueError(f"{section}.{key}: {err}") from None
        if s.is_grid:
            raise ValueError(f"{section}.{key}: {grid_hint}")
        if s.kind == "fixed":
            fixed[key] = value
        else:
            sampled[key] = s
    return fixed, sampled


def split_trajectory_params(kwargs: dict) -> tuple[dict, dict[str, Sampled]]:
    """The trajectory's ``(fixed, sampled)`` parameters (``split_sampled_params``)."""
    return split_sampled_params(kwargs, "trajectory", relative=False, grid_hint=(
        "a grid over a trajectory parameter is not supported (the run facts are those of one trajectory); draw it "
        "per run with a distribution instead"))


def representative(s: Sampled) -> np.ndarray:
    """The value a sampled trajectory parameter takes in the nominal trajectory (the run facts,
    the checks): the low end of a uniform range, a normal's mean, the first choice."""
    return np.asarray(s.params[0], float)


def entry_shape(trajectory, name: str, s: Sampled) -> tuple[int, ...]:
    """Shape of one draw of a sampled trajectory parameter: the shape the nominal trajectory
    stores for it (``MultiSine.phase``: ``(n, K)``, drawn entry by entry), else its own shape."""
    own = tuple(s.shape())
    stored = getattr(trajectory, name, None)
    if stored is None or not hasattr(stored, "shape"):
        return own
    try:
        fits = np.broadcast_shapes(own, tuple(stored.shape)) == tuple(stored.shape)
    except ValueError:
        fits = False
    return tuple(stored.shape) if fits else own


# ---- checks ------------------------------------------------------------------------------------


def _problem_path(section: str, err: Exception) -> tuple[str, str]:
    return f"{section}.module", str(err).splitlines()[0] if str(err) else type(err).__name__


def check_user_trajectory_section(config, system, name: str, fixed: dict, sampled: dict) -> tuple[list, object]:
    """Problems of the config's trajectory (user code, or a built-in with sampled parameters) and
    the nominal trajectory (None if it cannot be built)."""
    section = "trajectory"
    try:
        factory = trajectory_factory(config, name)
    except (UserCodeError, ValueError) as err:
        return [_problem_path(section, err)], None
    except Exception as err:  # noqa: BLE001 (a user's file may raise anything on import)
        return [(f"{section}.module", f"{config.trajectory.module}: importing it failed: {type(err).__name__}: {err}")], None
    source = source_of(config, section) if is_user_trajectory(config) else f"trajectory {name!r}"
    where = f"{section}.module" if is_user_trajectory(config) else section
    params = {**fixed, **{k: representative(s) for k, s in sampled.items()}}
    try:
        nominal = check_user_trajectory(factory, _arrays(params), None, source=source)
        shaped = {**fixed, **{k: np.broadcast_to(representative(s), entry_shape(nominal, k, s)) for k, s in sampled.items()}}
        nominal = check_user_trajectory(factory, _arrays(shaped), system, sampled=list(sampled), source=source)
    except UserCodeError as err:
        return [(where, str(err))], None
    return [], nominal


def check_user_controller_section(config, system, trajectory) -> list[tuple[str, str]]:
    """Problems of a user controller: file, name, base class, gains (names and every value of
    their support), and its methods traced at the plant's shapes with the sampled gains traced."""
    section = "controller"
    try:
        factory = controller_factory(config)
    except (UserCodeError, ValueError) as err:
        return [_problem_path(section, err)]
    except Exception as err:  # noqa: BLE001
        return [(f"{section}.module", f"{config.controller.module}: importing it failed: {type(err).__name__}: {err}")]
    source = source_of(config, section)
    names, any_name = accepted_parameters(factory)
    accepted = sorted(set(names) - {"model"})
    problems = []
    if not any_name:
        for key in config.controller.gains:
            if key not in names:
                problems.append((f"controller.gains.{key}", f"unknown gain for the user law {source}; allowed: "
                                                            f"{', '.join(accepted)}"))
    if problems:
        return problems
    gains = config.controller.gains
    varying = [k for k, s in gains.items() if s.kind != "fixed"]
    inject = {"model": system} if getattr(factory, "needs_model", False) else {}
    low = {k: (s.params[0] if s.kind == "fixed" else np.min(np.stack(
        [np.broadcast_to(v, s.shape()) for v in s.support()]), axis=0)) for k, s in gains.items()}
    try:
        for key in varying:  # every value a grid or a distribution's bounds can give, built concretely
            for value in gains[key].support():
                check_user_controller(factory, {**inject, **low, key: value}, None, source=source)
        check_user_controller(factory, low, system, trajectory, sampled=varying, source=source)
    except UserCodeError as err:
        problems.append((f"{section}.module", str(err)))
        return problems
    problems += _check_theorem(factory, {**inject, **low}, source)
    return problems


def _check_theorem(factory, gains: dict, source: str) -> list[tuple[str, str]]:
    """A law that declares one of the paper's theorems is judged by that theorem's gain
    conditions, read from its fields: refuse it now if they cannot be read (not after the run)."""
    from ..controllers._conditions import theorem_conditions

    law = factory(**gains)
    theorem = getattr(law, "theorem", None)
    if theorem is None:
        return []
    if theorem not in ("thm1", "thm2", "thm3"):
        return [("controller.module", f"{source}: theorem = {theorem!r}; allowed: 'thm1', 'thm2', 'thm3' or None")]
    try:
        theorem_conditions(law, lambda_min=1.0, lambda_d=1.0, stack_size=1, m1=1.0, z_bound=1.0)
    except Exception as err:  # noqa: BLE001
        return [("controller.module", f"{source}: declares theorem = {theorem!r}, whose gain conditions read the "
                                      f"law's fields, but {type(err).__name__}: {err} (give the law that theorem's "
                                      "gains, or set theorem = None)")]
    return []


def _arrays(params: dict) -> dict:
    return {k: (np.asarray(v, float) if isinstance(v, (list, tuple)) else v) for k, v in params.items()}


# ---- provenance --------------------------------------------------------------------------------


def file_record(path: str) -> dict:
    """``{path, sha256}`` of a user file (the manifest's record of the code that ran)."""
    p = pathlib.Path(path)
    digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
    return dict(path=str(p), sha256=digest)


def user_code_record(config) -> dict:
    """The manifest's ``user_code``: for each user section, where it came from and the file's hash
    (a Python object given to ``clx.experiments.run`` is recorded by its source, without a hash)."""
    out = {}
    for section in ("system", "controller", "trajectory"):
        cfg = getattr(config, section)
        obj = getattr(config, f"_{section}_object", None)
        if obj is not None:
            out[section] = dict(name=getattr(obj, "__qualname__", type(obj).__name__), source=describe_source(obj),
                                path=None, sha256=None, python_object=True)
        elif getattr(cfg, "module", None):
            out[section] = dict(name=cfg.name, **file_record(cfg.module), python_object=False)
    return out
