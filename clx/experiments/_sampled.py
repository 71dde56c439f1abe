"""Sampled values of a config (``sampling.*`` and gains): a number, a list, a distribution or a grid.

A *sampled value* is one of::

    3.0 | [1.0, 2.0]                 fixed (a number is broadcast to every entry)
    {uniform: [low, high]}           low <= high; low/high numbers or per-entry lists
    {log_uniform: [low, high]}       0 < low <= high
    {normal: [mean, std]}            std >= 0 (not for gains: it could draw a negative gain)
    {relative_uniform: r}            nominal * (1 + U(-r, r)), 0 <= r < 1 (theta, theta_hat0)
    {relative_normal: s}             nominal * (1 + s N(0, 1)), s >= 0   (theta, theta_hat0)
    {choice: [v1, v2, ...]}          uniformly one of the values
    {grid: [v1, v2, ...]}            a sweep axis: every value is run (n_samples each)
    nominal                          the system's theta (theta, theta_hat0)
"""

from __future__ import annotations

import dataclasses
import json
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, PlainSerializer

from .._errors import short_repr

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
        return isinstance(other, Sampled) and json.dumps(plain_data(self.raw)) == json.dumps(plain_data(other.raw))

    def __hash__(self):
        return hash(json.dumps(plain_data(self.raw)))


def plain_data(x):
    if isinstance(x, dict):
        return {str(k): plain_data(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain_data(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain_data(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def as_number(x, what: str) -> float:
    if isinstance(x, bool) or x is None:
        raise ValueError(f"{what} must be a number, got {short_repr(x)}")
    if isinstance(x, str):
        try:
            return float(x)  # YAML 1.1 reads 1e-6 (no dot) as a string
        except ValueError:
            raise ValueError(f"{what} must be a number, got {short_repr(x)}") from None
    if isinstance(x, (int, float, np.integer, np.floating)):
        return float(x)
    raise ValueError(f"{what} must be a number, got {type(x).__name__} {short_repr(x)}")


def as_array(x, what: str) -> np.ndarray:
    """A number, a list of numbers or a list of lists of numbers, as a finite float array."""
    if isinstance(x, (list, tuple)):
        if len(x) == 0:
            raise ValueError(f"{what} must not be an empty list")
        rows = [as_array(v, what) for v in x]
        if any(r.shape != rows[0].shape for r in rows):
            raise ValueError(f"{what} is a ragged list: {short_repr(x)}")
        if rows[0].ndim >= 2:
            raise ValueError(f"{what} nests too deep (at most a matrix): {short_repr(x)}")
        out = np.stack(rows)
    else:
        out = np.asarray(as_number(x, what), float)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{what} must be finite, got {short_repr(x)}")
    return out


def _pair(x, kind: str) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(x, dict):
        keys = {"uniform": ("low", "high"), "log_uniform": ("low", "high"), "normal": ("mean", "std")}[kind]
        if set(x) != set(keys):
            raise ValueError(f"{kind} takes [{keys[0]}, {keys[1]}] or {{{keys[0]}: .., {keys[1]}: ..}}, got {short_repr(x)}")
        x = [x[keys[0]], x[keys[1]]]
    if not isinstance(x, (list, tuple)) or len(x) != 2:
        raise ValueError(f"{kind} takes a list of two entries, got {short_repr(x)}")
    a, b = as_array(x[0], kind), as_array(x[1], kind)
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
            return Sampled("fixed", (as_array(raw, "a fixed value"),), plain_data(raw))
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
        r = as_array(arg, kind)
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
        values = [as_array(v, f"{kind} value") for v in arg]
        if any(v.shape != values[0].shape for v in values):
            raise ValueError(f"{kind} values must all have the same shape, got {[v.shape for v in values]}")
        params = tuple(values)
    return Sampled(kind, params, {kind: plain_data(arg)})


def _sampled_type(relative: bool, normal: bool = True, what: str = "value"):
    return Annotated[
        Any,
        BeforeValidator(lambda v: parse_sampled(v, relative=relative, normal=normal, what=what)),
        PlainSerializer(lambda s: s.raw if isinstance(s, Sampled) else s, return_type=Any),
    ]


SampledInput = _sampled_type(relative=False)
SampledParam = _sampled_type(relative=True)
SampledGain = _sampled_type(relative=False, normal=False, what="a gain")


def can_be_nonzero(value: Sampled) -> bool:
    """Whether a sampled value can be non-zero."""
    if value.kind == "fixed":
        return bool(np.any(value.params[0] != 0))
    if value.kind in ("choice", "grid"):
        return any(np.any(v != 0) for v in value.params)
    if value.kind in ("uniform", "log_uniform", "normal"):
        return bool(np.any(value.params[0] != 0) or np.any(value.params[1] != 0))
    return True
