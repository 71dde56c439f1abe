"""Reading a config: the safe YAML loader, ``--set`` overrides, pydantic's errors as dotted paths,
and ``load_config`` (parse, then the semantic checks), which refuses a bad config before any work."""

from __future__ import annotations

import copy
import inspect
import pathlib
import types
import typing
import warnings
from typing import Annotated, Any

import pydantic
from pydantic import BaseModel

from ._checks import check_semantics
from ._config_files import resolve_extends, resolve_modules
from .._errors import ConfigError, short_repr
from .._yaml import read_yaml, read_yaml_file
from ._schema import ExperimentConfig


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


def format_pydantic(err: pydantic.ValidationError) -> list[tuple[str, str]]:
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
            msg = f"{msg} (got {short_repr(e.get('input'))})"
        for repeat in (f"{path}: ", f"{path} "):  # "stack.times: stack.times must ..." says the path once
            if path and msg.startswith(repeat):
                msg = msg[len(repeat):]
        problems.append((path, msg))
    # a union (stack.times) reports each member's failure; keep one message per path and kind
    seen, unique = set(), []
    for p in problems:
        if p not in seen:
            seen.add(p)
            unique.append(p)
    return unique


def _put_objects(raw: dict, controller, trajectory, source) -> None:
    """A law / trajectory given as a Python object takes its section's ``name`` (its qualified
    name, unless the config names it) in place of a ``module`` or a built-in."""
    for section, obj in (("controller", controller), ("trajectory", trajectory)):
        if obj is None:
            continue
        entry = raw.setdefault(section, {})
        if not isinstance(entry, dict):
            raise ConfigError([(section, f"is {entry!r}, not a section")], source)
        if entry.get("module"):
            raise ConfigError([(f"{section}.module", f"both a module file and a Python {section} object were "
                                                     f"given; give one of them")], source)
        if not isinstance(entry.get("name"), str) or not entry.get("name"):
            entry["name"] = getattr(obj, "__qualname__", type(obj).__name__)


def load_config(path_or_dict, overrides=(), *, base_dir=None, controller=None, trajectory=None) -> ExperimentConfig:
    """Read (safe YAML loader), override (``"a.b=value"``), validate and check a config.

    ``path_or_dict``: a YAML file path, a mapping, or an ``ExperimentConfig`` (re-checked with the
    overrides applied). An ``extends:`` key is resolved first (``_config_files.resolve_extends``),
    the overrides apply to the merged config. Relative ``module`` paths (``system``,
    ``controller``, ``trajectory``) are resolved against the config file's folder (``base_dir``
    or the current directory for a mapping). ``controller`` / ``trajectory``: a class or factory (e.g. defined in a notebook cell)
    used in place of that section's ``module`` file or built-in name; it is checked like a file's.
    Raises ``ConfigError``.
    """
    source = None
    if isinstance(path_or_dict, ExperimentConfig):
        raw = path_or_dict.to_dict()
        base = pathlib.Path(base_dir or path_or_dict._config_dir or ".")
        controller = controller if controller is not None else path_or_dict._controller_object
        trajectory = trajectory if trajectory is not None else path_or_dict._trajectory_object
    elif isinstance(path_or_dict, dict):
        raw = copy.deepcopy(path_or_dict)
        base = pathlib.Path(base_dir or ".")
    else:
        p = pathlib.Path(path_or_dict)
        source = str(p)
        raw = read_yaml_file(p)
        base = pathlib.Path(base_dir) if base_dir else p.resolve().parent
    if not isinstance(raw, dict):
        raise ConfigError([("", f"a config is a mapping of sections, got {type(raw).__name__}")], source)
    if source is not None:  # extends: relative to the config's own file
        raw = resolve_extends(raw, pathlib.Path(source).resolve().parent, str(pathlib.Path(source).resolve()))
    else:
        raw = resolve_extends(raw, base)
    try:
        raw = apply_overrides(raw, overrides)
    except ConfigError as err:
        raise ConfigError(err.problems, source) from None
    resolve_modules(raw, base)
    _put_objects(raw, controller, trajectory, source)
    try:
        config = ExperimentConfig.model_validate(raw)
        config._controller_object, config._trajectory_object = controller, trajectory
        config._config_dir = str(base.resolve())
    except pydantic.ValidationError as err:
        problems = format_pydantic(err)
        # report the remaining problems too: check the config without the offending keys
        pruned = copy.deepcopy(raw)
        for e in err.errors():
            _delete(pruned, [p for p in e["loc"] if isinstance(p, str) and not (p[:1].isupper() or "[" in p)])
        for key, stand_in in _STAND_INS.items():  # so that the other keys can be checked
            pruned.setdefault(key, stand_in)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                pruned_config = ExperimentConfig.model_validate(pruned)
                pruned_config._controller_object, pruned_config._trajectory_object = controller, trajectory
                rest = check_semantics(pruned_config)
        except Exception:  # noqa: BLE001 (still broken: the first problems are enough)
            rest = []
        seen = {path for path, _ in problems}
        problems += [(path, msg) for path, msg in rest if not any(path.startswith(s) for s in seen)]
        raise ConfigError(problems, source) from None
    problems = check_semantics(config)
    if problems:
        raise ConfigError(problems, source)
    return config


# Stand-ins for refused required scalars, used only to check the rest of a refused config.
_STAND_INS = {"name": "x", "n_samples": 1, "t1": 1e300}


def _delete(raw: dict, path: list[str]) -> None:
    node = raw
    for part in path[:-1]:
        node = node.get(part) if isinstance(node, dict) else None
        if node is None:
            return
    if isinstance(node, dict) and path:
        node.pop(path[-1], None)

