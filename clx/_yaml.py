"""Reading YAML that someone else wrote: PyYAML's safe loader with bounds.

A config or a results folder's ``config.yaml`` may come from anyone, so reading one is bounded:
at most ``MAX_BYTES`` of UTF-8 text, ``MAX_DEPTH`` levels of nesting, ``MAX_NODES`` values once every
alias is expanded (a "billion laughs" document of a few lines would expand to 9^10 values for the
code that walks it), no recursive aliases, keys that are plain scalars, integers of at most
``MAX_INT_DIGITS`` digits, no duplicate keys. Merge keys (``<<: *defaults``) work, and an own key
overrides a merged one. Every refusal is a ``ConfigError`` with one line naming the problem and
where it is.
"""

from __future__ import annotations

import pathlib
import re

import yaml

from ._errors import ConfigError

MAX_BYTES = 2 * 2**20
MAX_DEPTH = 64
MAX_NODES = 200_000
MAX_INT_DIGITS = 40
MERGE_TAG = "tag:yaml.org,2002:merge"


class _Refused(yaml.YAMLError):
    def __init__(self, what: str, mark=None):
        super().__init__(what + (f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""))


def expanded_size(node, limit: int = MAX_NODES) -> int:
    """The number of values ``node`` stands for with every alias expanded, computed once per
    distinct node; raises ``_Refused`` beyond ``limit`` or on a recursive alias."""
    sizes: dict[int, int] = {}
    busy: set[int] = set()

    def size(n) -> int:
        key = id(n)
        if key in sizes:
            return sizes[key]
        if key in busy:
            raise _Refused("a recursive alias (an anchor used inside itself)", n.start_mark)
        busy.add(key)
        children = (n.value if isinstance(n, yaml.SequenceNode)
                    else [c for pair in n.value for c in pair] if isinstance(n, yaml.MappingNode) else [])
        total = 1
        for child in children:
            total += size(child)
            if total > limit:
                raise _Refused(f"more than {limit} values (aliases expanded)", n.start_mark)
        busy.discard(key)
        sizes[key] = total
        return total

    return size(node)


class BoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with the bounds of the module docstring."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(f"nested more than {MAX_DEPTH} levels deep", self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node):
        expanded_size(node)
        return super().construct_document(node)


def _construct_mapping(loader, node, deep=False):
    own = set()
    for key_node, _ in node.value:
        if key_node.tag == MERGE_TAG:
            continue
        if not isinstance(key_node, yaml.ScalarNode):
            raise _Refused(f"a key must be a plain name, not a {'list' if isinstance(key_node, yaml.SequenceNode) else 'mapping'}",
                           key_node.start_mark)
        key = loader.construct_object(key_node, deep=deep)
        if key in own:
            raise _Refused(f"duplicate key {key!r}", key_node.start_mark)
        own.add(key)
    loader.flatten_mapping(node)  # merge keys first, then the node's own keys, which override them
    return {loader.construct_object(k, deep=deep): loader.construct_object(v, deep=deep) for k, v in node.value}


def _construct_int(loader, node):
    digits = sum(ch.isdigit() for ch in node.value)
    if digits > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {digits} digits; at most {MAX_INT_DIGITS}", node.start_mark)
    return yaml.SafeLoader.construct_yaml_int(loader, node)


BoundedLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
BoundedLoader.add_constructor("tag:yaml.org,2002:int", _construct_int)
# YAML 1.1 (PyYAML) reads 1e12 and 1e-6, without a dot, as strings; YAML 1.2 and every user read
# them as numbers: so does clx.
BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def read_yaml(text: str, source: str = "<string>"):
    """The data of YAML ``text`` (``source`` names it in a refusal). Raises ``ConfigError``."""
    if len(text) > MAX_BYTES:
        raise ConfigError([("", f"{len(text)} characters of YAML; at most {MAX_BYTES}")], source)
    try:
        return yaml.load(text, Loader=BoundedLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as err:
        raise ConfigError([("", f"not valid YAML: {_one_line(err)}")], source) from None
    except RecursionError:
        raise ConfigError([("", f"not valid YAML: nested too deeply (at most {MAX_DEPTH} levels)")], source) from None


def read_yaml_file(path, what: str = "config file") -> object:
    """The data of the YAML file at ``path``: a regular file of at most ``MAX_BYTES`` of UTF-8."""
    p = pathlib.Path(path)
    if not p.exists():
        raise ConfigError([("", f"{what} {str(p)!r} does not exist")], str(p))
    if not p.is_file():
        raise ConfigError([("", f"{what} {str(p)!r} is not a regular file")], str(p))
    try:
        with open(p, "rb") as f:
            data = f.read(MAX_BYTES + 1)
    except OSError as err:
        raise ConfigError([("", f"cannot read {what} {str(p)!r}: {err.strerror or err}")], str(p)) from None
    if len(data) > MAX_BYTES:
        raise ConfigError([("", f"{what} {str(p)!r} is larger than {MAX_BYTES} bytes")], str(p))
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError([("", f"{what} {str(p)!r} is not UTF-8 text (byte {data[err.start]:#04x} at offset "
                                f"{err.start})")], str(p)) from None
    return read_yaml(text, str(p))


def _one_line(err: yaml.YAMLError) -> str:
    """PyYAML's message on one line: the problem and its line and column."""
    if isinstance(err, yaml.MarkedYAMLError):
        where = err.problem_mark
        text = " ".join(filter(None, [err.context, err.problem]))
        return text + (f" (line {where.line + 1}, column {where.column + 1})" if where is not None else "")
    return " ".join(str(err).split())
