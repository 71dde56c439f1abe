"""A config file's references to other files, resolved against the file that names them:
``extends:`` (a parent config whose keys this file's keys override) and ``module:`` (a user's
Python file in the ``system``, ``controller`` or ``trajectory`` section).

``extends: other.yaml`` (a path relative to the config's file) loads that config, itself resolved
the same way, and applies this file's keys on top: mappings merge key by key, anything else (a
list, a number, ``null``) replaces the parent's value. A cycle is refused with the chain that
closes it; at most ``MAX_EXTENDS`` files are chained. Each file is read by ``clx._yaml`` with its
bounds. The resolved config (what a results folder records) holds the merged keys and no
``extends``, so a folder never depends on the parent file: a changed parent changes the resolved
config, hence the fingerprint a resume is checked against.
"""

from __future__ import annotations

import pathlib

from .._errors import ConfigError
from .._yaml import read_yaml_file

MAX_EXTENDS = 16
USER_SECTIONS = ("system", "controller", "trajectory")  # the sections that may name a ``module:`` file


def resolve_modules(raw: dict, base: pathlib.Path) -> None:
    """Make every section's relative ``module:`` path absolute against ``base``, in place."""
    for section in USER_SECTIONS:
        if isinstance(raw.get(section), dict) and raw[section].get("module"):
            module = pathlib.Path(str(raw[section]["module"])).expanduser()
            raw[section]["module"] = str(module if module.is_absolute() else (base / module).resolve())


def merged(parent: dict, child: dict) -> dict:
    """``child`` applied on top of ``parent``: mappings merged recursively, other values replaced."""
    out = dict(parent)
    for key, value in child.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def resolve_extends(raw: dict, base: pathlib.Path, source: str | None = None, chain: tuple = ()) -> dict:
    """``raw`` (read from a file in folder ``base``, named ``source``) with its ``extends:`` chain
    applied beneath it and ``extends`` removed. A parent's relative ``module:`` paths are resolved
    against the parent's own folder. Raises ``ConfigError``."""
    if "extends" not in raw:
        return raw
    raw = dict(raw)
    target = raw.pop("extends")
    where = " -> ".join([*chain, source or "<config>"])
    if not isinstance(target, str) or not target.strip():
        raise ConfigError([("extends", f"must be the path of a config file (relative to {where}), got {target!r}")],
                          source)
    path = pathlib.Path(target).expanduser()
    path = (path if path.is_absolute() else base / path).resolve()
    names = [*chain, source or "<config>"]
    if str(path) in names:
        raise ConfigError([("extends", f"a cycle of extends: {' -> '.join(names + [str(path)])}")], source)
    if len(names) > MAX_EXTENDS:
        raise ConfigError([("extends", f"more than {MAX_EXTENDS} files chained by extends: {' -> '.join(names)}")],
                          source)
    parent = read_yaml_file(path, f"the config extended by {source or 'this config'}")
    if not isinstance(parent, dict):
        raise ConfigError([("extends", f"{path} holds a {type(parent).__name__}, not a config")], source)
    parent = resolve_extends(parent, path.parent, str(path), tuple(names))
    resolve_modules(parent, path.parent)
    return merged(parent, raw)
