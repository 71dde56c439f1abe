"""A results folder read as data: its recorded config and plan, checked without importing anything.

A folder may come from anyone, and a config's ``module:`` keys name Python files that run when
imported. So ``load`` and ``report`` read recorded facts only, and ``resume`` first checks the
recorded config against the plan's fingerprint and every user file against its recorded sha256,
and imports only files inside the folder of the original config (``config_dir`` in plan.json),
never one inside the results folder itself, unless the user names the file (``allow_modules``).
"""

from __future__ import annotations

import pathlib

import pydantic

from .._errors import FolderError
from .._yaml import read_yaml_file
from ._loading import format_pydantic
from ._schema import ExperimentConfig
from ..results._files import read_record
from ..results._store import changed_files


def recorded_config(folder) -> ExperimentConfig:
    """The resolved config in ``folder/config.yaml``, validated against the schema only (no
    semantic checks: they would import the user's files). Raises ``FolderError``."""
    path = pathlib.Path(folder) / "config.yaml"
    raw = read_yaml_file(path, "the folder's config.yaml")
    if not isinstance(raw, dict):
        raise FolderError([("", f"{path} holds a {type(raw).__name__}, not a config")])
    try:
        return ExperimentConfig.model_validate(raw)
    except pydantic.ValidationError as err:
        raise FolderError(format_pydantic(err), str(path)) from None


def _inside(path: pathlib.Path, folder: pathlib.Path) -> bool:
    return path == folder or folder in path.parents


def check_resumable(folder, allow_modules=()) -> None:
    """Refuse (``FolderError``, every problem at once) to resume ``folder`` when its config.yaml
    does not match its plan's fingerprint, a user file changed since its chunks were computed, or
    a user file lies inside the results folder or outside the original config's folder and is not
    in ``allow_modules``. Imports nothing."""
    folder = pathlib.Path(folder)
    plan = read_record(folder / "plan.json")
    config = recorded_config(folder)
    fingerprint = config.fingerprint(import_user_code=False)
    if plan.get("fingerprint") != fingerprint:
        raise FolderError([("", f"{folder}/config.yaml is not the config its chunks were computed with (its "
                                f"fingerprint is {fingerprint}, plan.json records {plan.get('fingerprint')!r}); "
                                "restore it, or run the original config with --out")])
    files = config.user_files()
    recorded = plan.get("user_files")
    problems = [] if not isinstance(recorded, dict) else changed_files(recorded, files)
    config_dir = plan.get("config_dir")
    home = pathlib.Path(config_dir).resolve() if isinstance(config_dir, str) and pathlib.Path(config_dir).is_absolute() else None
    allowed = {pathlib.Path(p).expanduser().resolve() for p in allow_modules}
    where = folder.resolve()
    for key, record in files.items():
        path = pathlib.Path(record["path"])
        if path.resolve() in allowed:
            continue
        ask = f"pass --allow-module {path} to run it (it executes as Python)"
        if not path.is_absolute():
            problems.append((key, f"{path} is a relative path, which clx never records; {ask}"))
        elif _inside(path.resolve(), where):
            problems.append((key, f"{path} lies inside the results folder: a folder is data, and clx imports no code "
                                  f"from one; {ask}"))
        elif home is None or not _inside(path.resolve(), home):
            problems.append((key, f"{path} is outside the folder of the original config "
                                  f"({config_dir if home is not None else 'not recorded'}); {ask}"))
        elif not isinstance(recorded, dict):
            problems.append((key, f"plan.json records no sha256 of {path}; {ask}"))
    if problems:
        raise FolderError(problems)
