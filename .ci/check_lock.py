"""Check that requirements.lock matches pyproject.toml: every dependency (dev extras included) is
locked at exactly one version that satisfies its range, and the environment has the locked
versions installed. Exit status 1 with one line per problem."""

import pathlib
import re
import sys
from importlib import metadata

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

try:
    import tomllib
except ImportError:  # Python 3.10
    from pip._vendor import tomli as tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def locked_versions(path):
    pins, problems = {}, []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        match = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if match is None:
            problems.append(f"{path.name}:{number}: not an exact pin 'name==version': {line!r}")
            continue
        name = canonicalize_name(match[1])
        if name in pins:
            problems.append(f"{path.name}:{number}: {match[1]} is pinned twice")
        pins[name] = Version(match[2])
    return pins, problems


def main() -> int:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = [Requirement(r) for r in project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        requirements += [Requirement(r) for r in extra]
    pins, problems = locked_versions(ROOT / "requirements.lock")
    for req in requirements:
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = canonicalize_name(req.name)
        if name == canonicalize_name(project["name"]):  # an extra naming another (clx[cluster]): its own entries count
            continue
        if name not in pins:
            problems.append(f"requirements.lock lacks {req.name} (pyproject: {req})")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"requirements.lock pins {req.name}=={pins[name]}, outside pyproject's range {req}")
    for name, version in pins.items():
        try:
            installed = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            problems.append(f"{name}=={version} is locked but not installed")
            continue
        if installed != version:
            problems.append(f"{name}: {installed} installed, {version} locked")
    for line in problems:
        print(line, file=sys.stderr)
    if not problems:
        print(f"requirements.lock: {len(pins)} pins, consistent with pyproject.toml and installed")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
