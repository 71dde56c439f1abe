"""A system factory's own arguments drawn per run (``system: {module: arm.py, name: make_arm,
m2: {relative_uniform: 0.2}}``): link masses, lengths, any keyword of a built-in or user factory,
in the forms ``theta`` takes (``clx.experiments._sampled``). A relative form is relative to the
factory's default for that keyword.

A plant is defined by its ``theta`` (``clx.systems``): a sample's plant is the nominal system with
``theta = factory(**fixed, **drawn).theta``, computed on the host before the batch (so the table's
``theta_*`` columns, ``m1``/``m2`` and the run are the factory's). A drawn argument may change
nothing but ``theta``: an argument that changes the plant's structure (a known length held
outside ``theta``) is refused when the config is checked.
"""

from __future__ import annotations

import dataclasses
import inspect

import equinox as eqx
import jax.tree_util as jtu
import numpy as np

from ._plants import box_vertices, theta_box
from ._sampled import Sampled
from ._user_sections import split_sampled_params
from ..systems._system import inertia_bounds


def factory_defaults(factory) -> dict:
    """The keyword defaults of a class (dataclass fields) or a factory function."""
    if inspect.isclass(factory) and dataclasses.is_dataclass(factory):
        fields = [f for f in dataclasses.fields(factory) if f.init and f.default is not dataclasses.MISSING]
        return {f.name: f.default for f in fields}
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return {}
    return {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}


def split_system_params(overrides: dict, factory) -> tuple[dict, dict[str, Sampled], dict[str, np.ndarray]]:
    """``(fixed, sampled, nominal)`` of the system section's keyword overrides: a mapping value is
    drawn per run; ``nominal[k]`` is the factory's default for ``k`` (what relative forms scale).
    Raises ``ValueError`` starting with ``system.<key>:`` for a bad form, a grid, or a relative
    form without a default."""
    fixed, sampled = split_sampled_params(overrides, "system", relative=True, grid_hint=(
        "a grid over a system argument is not supported; draw it per run with a distribution (or sweep "
        "sampling.theta)"))
    defaults, nominal = factory_defaults(factory), {}
    for key, s in sampled.items():
        if s.is_relative:
            try:
                nominal[key] = np.asarray(defaults[key], float)
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"system.{key}: {s.kind} is relative to the factory's default, and it has no "
                                 f"numeric default for {key!r}; give an absolute form ({{uniform: [low, high]}}, ...)") from None
    return fixed, sampled, nominal


def nominal_value(s: Sampled, nominal: np.ndarray | None) -> np.ndarray:
    """The argument's value in the nominal plant: the default for a relative form, else the low
    end of a range, a normal's mean, the first choice."""
    return np.asarray(nominal if s.is_relative else s.params[0], float)


def argument_shape(s: Sampled, nominal: np.ndarray | None) -> tuple[int, ...]:
    """Shape of one draw: the default's for a relative form, else the form's own."""
    return tuple(np.shape(nominal)) if s.is_relative else tuple(s.shape())


@dataclasses.dataclass
class PlantArguments:
    """The drawn arguments of a plan's system and the ``theta`` each row of them gives."""

    factory: object
    fixed: dict
    names: list
    cache: dict = dataclasses.field(default_factory=dict)

    def theta(self, drawn: dict[str, np.ndarray]) -> np.ndarray:
        """``factory(**fixed, **row).theta`` for each row of ``drawn`` (name -> (S, ...)), one
        factory call per distinct row."""
        count = len(next(iter(drawn.values())))
        rows = []
        for i in range(count):
            row = {k: np.asarray(drawn[k][i], float) for k in self.names}
            key = b"".join(row[k].tobytes() for k in self.names)
            if key not in self.cache:
                self.cache[key] = np.asarray(self.factory(**self.fixed, **_scalars(row)).theta, float)
            rows.append(self.cache[key])
        return np.stack(rows)


def _scalars(row: dict) -> dict:
    return {k: (float(v) if v.ndim == 0 else v) for k, v in row.items()}


def check_plant_arguments(factory, fixed: dict, sampled: dict[str, Sampled], nominal: dict,
                          system) -> list[tuple[str, str]]:
    """Problems of drawn arguments: each must change only ``theta`` (the rest of the plant is
    compared at every corner of the drawn range), and ``M(q)`` must be positive definite there."""
    boxes = {k: theta_box(s, nominal.get(k, np.asarray(s.params[0], float)))[0] for k, s in sampled.items()}
    if any(s.kind == "choice" for s in sampled.values()):
        boxes = {k: (np.min(np.stack(s.support()), 0), np.max(np.stack(s.support()), 0)) if s.kind == "choice"
                 else boxes[k] for k, s in sampled.items()}
    flat_low = np.concatenate([np.ravel(lo) for lo, _ in boxes.values()])
    flat_high = np.concatenate([np.ravel(hi) for _, hi in boxes.values()])
    shapes = {k: np.shape(lo) for k, (lo, _) in boxes.items()}
    reference = _structure(system)
    thetas = []
    for corner in box_vertices(flat_low, flat_high):
        args, start = {}, 0
        for k, shape in shapes.items():
            size = int(np.prod(shape))
            args[k] = corner[start:start + size].reshape(shape)
            start += size
        try:
            plant = factory(**fixed, **_scalars(args))
        except Exception as err:  # noqa: BLE001 (a user's factory may raise anything)
            return [(f"system.{next(iter(sampled))}", f"the factory refuses a corner of the drawn range "
                                                      f"{_show(args)}: {type(err).__name__}: {err}")]
        if not _same_structure(_structure(plant), reference):
            return [(f"system.{next(iter(sampled))}", f"drawing {', '.join(sampled)} changes the plant beyond its "
                                                      "theta (at the corner " + _show(args) + "); only arguments that "
                                                      "enter theta can be drawn per run")]
        thetas.append(np.asarray(plant.theta, float))
    lo, hi = inertia_bounds(system, thetas=np.stack(thetas))
    bad = np.flatnonzero(~(lo > 1e-12 * np.maximum(np.abs(hi), 1e-300)))
    if bad.size:
        return [(f"system.{next(iter(sampled))}", f"can draw plants whose M(q) is not positive definite (smallest "
                                                  f"eigenvalue {lo[bad[0]]:.4g} at a corner of the drawn range); "
                                                  "narrow the range")]
    return []


def _structure(system):
    """Everything of the plant but ``theta``: its static part and its other array leaves."""
    rest = eqx.tree_at(lambda s: s.theta, system, replace=None, is_leaf=lambda x: x is None)
    dynamic, static = eqx.partition(rest, eqx.is_array)
    return static, [np.asarray(x) for x in jtu.tree_leaves(dynamic)]


def _same_structure(a, b) -> bool:
    (static_a, leaves_a), (static_b, leaves_b) = a, b
    try:
        same_static = bool(static_a == static_b)
    except Exception:  # noqa: BLE001 (a static field without a usable ==)
        same_static = False
    return (same_static and len(leaves_a) == len(leaves_b)
            and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(leaves_a, leaves_b)))


def _show(args: dict) -> str:
    return "{" + ", ".join(f"{k}: {np.round(v, 6).tolist()}" for k, v in args.items()) + "}"
