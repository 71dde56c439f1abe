"""Sampling: the Plan of an experiment and the per-sample inputs it draws.

Sample ``i`` is repetition ``j = i % n_samples`` at grid point ``g = i // n_samples``; its random
inputs come from ``fold_in(PRNGKey(seed), j)``, folded again with a fixed number per input name
(``input_key``), so they depend on ``(seed, j, input name)`` only: never on the chunk, and the same
at every grid point (common random numbers across a sweep). A sample's ``m1, m2`` are Property 1's
bounds of its plant, computed by ``clx.systems.inertia_bounds`` (the same numbers as
``clx.theorem_constant``).

With a ``perturbation`` section, the levels are inputs ``perturbation.<level>`` like any other
(fixed, random or a grid axis) and each sample carries ``perturbation_key``: the key of input name
``perturbation`` (the same folding), from which ``clx.Perturbation.from_key`` draws its waveforms
(frequencies, phases) at measure time: a sample's waveform depends on ``(seed, j)`` only, and a
level only scales it.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from ..systems._system import inertia_bounds
from ._columns import RESERVED_COLUMNS
from ._sampled import Sampled, can_be_nonzero
from ._jax_setup import enable_x64
from ._schema import ExperimentConfig
from ._sections import perturbation_entries
from ._shells import SHELL_DIRECTIONS, place_on_shells, shell_entries, unit_direction
from ._plant_params import PlantArguments, argument_shape
from ._user_sections import entry_shape

PERTURBATION_KEY = "perturbation"  # the input name whose key draws a sample's perturbation waveforms
ACTIVE_LEVELS = ("noise_rms", "disturbance_max", "coulomb", "drift")  # the levels that switch an input on



def input_key(name: str) -> int:
    """The fixed number a sampled input's name folds into its sample's key."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def draw(s: Sampled, key, shape, nominal):
    """One random draw of ``s`` with the entry shape ``shape`` (jax, traceable)."""
    dtype = jnp.float64
    if s.kind in ("uniform", "log_uniform", "normal"):
        a = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        b = jnp.broadcast_to(jnp.asarray(s.params[1], dtype), shape)
        if s.kind == "uniform":
            return a + (b - a) * jax.random.uniform(key, shape, dtype)
        if s.kind == "log_uniform":
            return jnp.exp(jnp.log(a) + (jnp.log(b) - jnp.log(a)) * jax.random.uniform(key, shape, dtype))
        return a + b * jax.random.normal(key, shape, dtype)
    if s.kind == "relative_uniform":
        r = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        return nominal * (1.0 + r * jax.random.uniform(key, shape, dtype, minval=-1.0, maxval=1.0))
    if s.kind == "relative_normal":
        r = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        return nominal * (1.0 + r * jax.random.normal(key, shape, dtype))
    if s.kind == "choice":
        values = jnp.asarray(np.stack(s.params), dtype)
        if values.shape[1:] == tuple(shape):
            return values[jax.random.randint(key, (), 0, values.shape[0])]
        idx = jax.random.randint(key, shape, 0, values.shape[0])  # scalar candidates, each entry
        return values[idx]
    raise ValueError(f"not a random kind: {s.kind}")


def plant_inertia_bounds(system, thetas: np.ndarray, cache: dict) -> tuple[np.ndarray, np.ndarray]:
    """``m1, m2`` of ``system`` with each row of ``thetas`` (``clx.systems.inertia_bounds``),
    computed once per distinct row and remembered in ``cache`` (theta bytes -> (m1, m2))."""
    thetas = np.asarray(thetas, float)
    uniq, inverse = np.unique(thetas, axis=0, return_inverse=True)
    todo = [u for u in range(len(uniq)) if uniq[u].tobytes() not in cache]
    if todo:
        m1, m2 = inertia_bounds(system, thetas=uniq[todo])  # the basis of M is computed once per system
        for k, u in enumerate(todo):
            cache[uniq[u].tobytes()] = (float(m1[k]), float(m2[k]))
    pairs = np.array([cache[row.tobytes()] for row in uniq]).reshape(-1, 2)
    inverse = inverse.reshape(-1)
    return pairs[inverse, 0], pairs[inverse, 1]


@dataclasses.dataclass
class Plan:
    """A validated experiment, everything fixed before the first chunk: the nominal plant, the
    trajectory and stack, the controller class, the save times, and how every input is sampled.

    ``inputs_spec``: input name -> (Sampled, entry shape, grid axis index or None); inputs are
    ``q0, theta, theta_hat0, dq0``, ``gain.<name>`` for the gains that vary per sample and
    ``trajectory.<name>`` for the trajectory parameters drawn per run (``trajectory_params``;
    the batch builds the trajectory from ``trajectory_factory`` and ``trajectory_fixed`` with
    them, inside the vmap, as it builds the controller from its sampled gains), and
    ``system.<name>`` for the system factory's arguments drawn per run (``plant_arguments``
    turns them into each sample's ``theta`` on the host)."""

    config: ExperimentConfig
    out: pathlib.Path
    system: object
    trajectory: object
    stack: object
    controller_cls: type
    controller_extra: dict
    ts: np.ndarray
    inputs_spec: dict
    gain_names: list
    bounds_cache: dict = dataclasses.field(default_factory=dict)
    _random_jit: object = None
    _key_jit: object = None
    trajectory_params: list = dataclasses.field(default_factory=list)
    trajectory_factory: object = None
    trajectory_fixed: dict = dataclasses.field(default_factory=dict)
    plant_arguments: PlantArguments | None = None  # system factory arguments drawn per run
    nominals: dict = dataclasses.field(default_factory=dict)  # input name -> what its relative forms scale
    _shell_jit: object = None

    # -- sizes
    @property
    def n(self) -> int:
        return self.system.n

    @property
    def p(self) -> int:
        return self.system.p

    @property
    def chunk_size(self) -> int:
        return self.config.resolved_chunk_size

    @property
    def n_total(self) -> int:
        return self.config.n_total

    @property
    def n_chunks(self) -> int:
        return self.config.n_chunks

    def chunk_indices(self, c: int) -> tuple[np.ndarray, int]:
        """Sample indices of chunk ``c``, padded to ``chunk_size`` by repeating the last one,
        and the number of real samples."""
        if not 0 <= c < self.n_chunks:
            raise IndexError(f"chunk {c} out of range 0..{self.n_chunks - 1}")
        start = c * self.chunk_size
        stop = min(start + self.chunk_size, self.n_total)
        idx = np.arange(start, stop, dtype=np.int64)
        pad = self.chunk_size - len(idx)
        if pad:
            idx = np.concatenate([idx, np.full(pad, stop - 1, np.int64)])
        return idx, stop - start

    # -- inputs
    def _random_draws(self):
        if self._random_jit is None:
            random_specs = {k: v for k, v in self.inputs_spec.items() if v[0].is_random}
            seed = self.config.seed
            theta = jnp.asarray(self.system.theta, jnp.float64)
            nominals = {k: jnp.asarray(v, jnp.float64) for k, v in self.nominals.items()}

            def draw_one(j):
                key = jax.random.fold_in(jax.random.PRNGKey(seed), j)
                return {name: draw(s, jax.random.fold_in(key, input_key(name)), shape, nominals.get(name, theta))
                        for name, (s, shape, _) in random_specs.items()}

            self._random_jit = jax.jit(jax.vmap(draw_one))
        return self._random_jit

    @property
    def perturbed(self) -> bool:
        """Whether the runs get robustness inputs: a ``perturbation`` section some level of which can
        be non-zero. A section with every level fixed at 0 runs the exact loop (``perturbation=None``),
        so its table is the exact one bit for bit; a zero level inside a perturbed batch adds exact
        zeros but is a different XLA program, equal to the exact path only to rounding (~1e-14)."""
        entries = perturbation_entries(self.config.perturbation)
        return any(can_be_nonzero(entries[k]) for k in ACTIVE_LEVELS if k in entries)

    def perturbation_keys(self, j: np.ndarray) -> np.ndarray:
        """The perturbation key of each repetition ``j`` (uint32, one row per sample)."""
        if self._key_jit is None:
            seed = self.config.seed

            def key_one(jj):
                key = jax.random.fold_in(jax.random.PRNGKey(seed), jj)
                return jax.random.fold_in(key, input_key(PERTURBATION_KEY))

            self._key_jit = jax.jit(jax.vmap(key_one))
        return np.asarray(self._key_jit(jnp.asarray(j)))

    def sample_inputs(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Per-sample inputs of the batch function (numpy, leading axis = samples), with each
        sample's Property 1 bounds ``m1``, ``m2``."""
        indices = np.asarray(indices, np.int64)
        cfg = self.config
        j = indices % cfg.n_samples
        g = indices // cfg.n_samples
        multi = np.unravel_index(g, cfg.grid_shape) if cfg.grid_shape else ()
        random = {k: np.asarray(v) for k, v in self._random_draws()(jnp.asarray(j)).items()}
        nominal = np.asarray(self.system.theta, float)
        out = {}
        for name, (s, shape, axis) in self.inputs_spec.items():
            count = len(indices)
            if s.is_random:
                value = random[name]
            elif s.kind == "nominal":
                value = np.broadcast_to(nominal, (count,) + shape)
            elif s.kind == "fixed":
                value = np.broadcast_to(s.params[0], (count,) + shape)
            else:  # grid
                values = np.stack([np.broadcast_to(v, shape) for v in s.params])
                value = values[multi[axis]]
            out[name] = np.ascontiguousarray(value, dtype=np.float64)
        if self.plant_arguments is not None:  # the run's theta is its drawn arguments' (plant_params)
            drawn = {k: out[f"system.{k}"] for k in self.plant_arguments.names}
            out["theta"] = np.ascontiguousarray(self.plant_arguments.theta(drawn))
        if cfg.sampling.q0_relative_to_desired:
            out["q0"] = out["q0"] + self.desired_q0(out)
        if cfg.sampling.shell is not None:  # q0 (and theta_hat0) on the shells (clx.experiments._shells)
            out = place_on_shells(out, self.shell_directions(j), self.desired_q0(out))
        out["m1"], out["m2"] = plant_inertia_bounds(self.system, out["theta"], self.bounds_cache)
        if self.perturbed:
            out["perturbation_key"] = self.perturbation_keys(j)
        return out

    def shell_directions(self, j: np.ndarray) -> dict[str, np.ndarray]:
        """The unit directions of each repetition ``j`` on the shells (``SHELL_DIRECTIONS``)."""
        if self._shell_jit is None:
            seed, dims = self.config.seed, {"e0": self.n, "theta_tilde0": self.p}
            names = list(shell_entries(self.config.sampling.shell))

            def one(jj):
                key = jax.random.fold_in(jax.random.PRNGKey(seed), jj)
                return {k: unit_direction(jax.random.fold_in(key, input_key(SHELL_DIRECTIONS[k])), dims[k])
                        for k in names}

            self._shell_jit = jax.jit(jax.vmap(one))
        return {k: np.asarray(v) for k, v in self._shell_jit(jnp.asarray(j)).items()}

    def desired_q0(self, inputs: dict) -> np.ndarray:
        """``q_d(0)`` of each sample's trajectory (host values, one row per sample)."""
        count = len(inputs["q0"])
        if not self.trajectory_params:
            return np.broadcast_to(np.asarray(self.trajectory.position(0.0), float), (count, self.n))
        drawn = {k: jnp.asarray(inputs[f"trajectory.{k}"]) for k in self.trajectory_params}
        return np.asarray(jax.vmap(lambda d: self.sample_trajectory(
            {f"trajectory.{k}": v for k, v in d.items()}).position(0.0))(drawn), float)

    # -- controllers
    def make_controller(self, gains: dict):
        """The law with these gains. Built with constants evaluated at once, so that inside a batch
        program's trace the fixed gains stay concrete values (``simulate`` then solves the stack
        filter outside the program when ``beta`` is fixed); sampled gains stay traced."""
        with jax.ensure_compile_time_eval():
            return self.controller_cls(**self.controller_extra, **gains)

    def sample_trajectory(self, inputs: dict):
        """The trajectory of one sample: the nominal one, or built with its drawn parameters."""
        if not self.trajectory_params:
            return self.trajectory
        drawn = {k: inputs[f"trajectory.{k}"] for k in self.trajectory_params}
        return self.trajectory_factory(**self.trajectory_fixed, **drawn)

    def grid_point_gains(self, grid_index: int) -> dict:
        """The gains of grid point ``grid_index``: the fixed ones and the grid values there; a
        random gain enters at the low end of its support (what a gain condition must survive)."""
        cfg = self.config
        multi = np.unravel_index(grid_index, cfg.grid_shape) if cfg.grid_shape else ()
        gains = dict(cfg.fixed_gains())
        for name in self.gain_names:
            s, shape, axis = self.inputs_spec[f"gain.{name}"]
            if s.is_grid:
                gains[name] = np.asarray(s.params[multi[axis]])
            else:
                gains[name] = np.min(np.stack([np.broadcast_to(v, shape) for v in s.support()]), axis=0)
        return gains

    # -- tables
    def input_columns(self, inputs: dict) -> dict[str, np.ndarray]:
        """The sampled inputs as summary columns (``q0_0``, ``theta_3``, ``kp``, ...)."""
        cols = {}
        for name, (s, shape, _) in self.inputs_spec.items():
            if name == "dq0" and not self.config.sampling.violate_assumption1:
                continue
            base = name[len("gain."):] if name.startswith("gain.") else name.replace("trajectory.", "trajectory_", 1)
            base = base.replace("system.", "system_", 1).replace("shell.", "shell_", 1)
            base = base[len("perturbation."):] if base.startswith("perturbation.") else base
            if name.startswith("gain.") and base in RESERVED_COLUMNS:
                base = f"gain_{base}"
            v = inputs[name]
            if not shape:
                cols[base] = v
            else:
                for ij in np.ndindex(*shape):
                    cols[base + "_" + "_".join(map(str, ij))] = v[(slice(None),) + ij]
        return cols

    def cache_key(self) -> tuple:
        """What identifies the compiled batch function of this plan within a process: the config,
        its user files' versions and the identity of a law / trajectory given as a Python object."""
        cfg = self.config
        modules = [getattr(cfg, section).module for section in ("system", "controller", "trajectory")]
        stamps = tuple(os.stat(m).st_mtime_ns if m and os.path.exists(m) else None for m in modules)
        objects = (id(cfg._controller_object) if cfg._controller_object is not None else None,
                   id(cfg._trajectory_object) if cfg._trajectory_object is not None else None)
        return (cfg.fingerprint(), stamps, objects, bool(jax.config.jax_enable_x64))


def make_plan(config: ExperimentConfig, out) -> Plan:
    """Build the plan of ``config`` writing to folder ``out`` (nothing is computed yet)."""
    enable_x64()
    system = config.build_system()
    cls = config.controller_class()
    extra = {"model": system} if getattr(cls, "needs_model", False) else {}
    n, p = system.n, system.p
    grid_axes = [path for path, _ in config.grid_axes()]
    spec = {}
    dims = {"q0": (n,), "theta": (p,), "theta_hat0": (p,), "dq0": (n,)}
    for name, s in config.sampling.entries().items():
        axis = grid_axes.index(f"sampling.{name}") if s.is_grid else None
        spec[name] = (s, dims[name], axis)
    gain_names = []
    for name, s in config.controller.gains.items():
        if s.kind == "fixed":
            continue
        axis = grid_axes.index(f"controller.gains.{name}") if s.is_grid else None
        spec[f"gain.{name}"] = (s, tuple(s.shape()), axis)
        gain_names.append(name)
    for name, s in perturbation_entries(config.perturbation).items():  # every level is a column
        axis = grid_axes.index(f"perturbation.{name}") if s.is_grid else None
        spec[f"perturbation.{name}"] = (s, (), axis)
    for name, s in shell_entries(config.sampling.shell).items():  # the radii, scalars per sample
        axis = grid_axes.index(f"sampling.shell.{name}") if s.is_grid else None
        spec[f"shell.{name}"] = (s, (), axis)
    trajectory = config.build_trajectory()
    traj_fixed, traj_sampled = config.trajectory_params()
    for name, s in traj_sampled.items():
        spec[f"trajectory.{name}"] = (s, entry_shape(trajectory, name, s), None)
    system_fixed, system_drawn, system_nominal = config.system_params()
    for name, s in system_drawn.items():
        spec[f"system.{name}"] = (s, argument_shape(s, system_nominal.get(name)), None)
    plant_arguments = None
    if system_drawn:
        plant_arguments = PlantArguments(config.system_factory(), _float_lists(system_fixed), list(system_drawn))
    return Plan(
        config=config, out=pathlib.Path(out), system=system, trajectory=trajectory,
        stack=config.build_stack(), controller_cls=cls, controller_extra=extra,
        ts=np.linspace(0.0, config.t1, config.output.n_save), inputs_spec=spec, gain_names=gain_names,
        trajectory_params=list(traj_sampled), trajectory_factory=config.trajectory_factory(),
        trajectory_fixed=_float_lists(traj_fixed), plant_arguments=plant_arguments,
        nominals={f"system.{k}": v for k, v in system_nominal.items()},
    )


def _float_lists(params: dict) -> dict:
    return {k: (np.asarray(v, float) if isinstance(v, (list, tuple)) else v) for k, v in params.items()}
