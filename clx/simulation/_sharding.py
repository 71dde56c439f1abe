"""Spread a batch over this host's devices: the batch axis sharded with ``jax.sharding``.

A batch function (``inputs -> outputs``, every input and output carrying the batch on its leading
axis, e.g. ``jax.vmap(one_run)``) is jitted with its inputs placed as
``NamedSharding(Mesh(devices, ("batch",)), P("batch"))`` and run by ``jax.shard_map``: each device
runs the function on its own slice of the runs, with no communication (the runs are independent;
a lock-step batch, ``clx.simulate(..., lockstep=True)``, is then one per device, not one across
the devices that would synchronise them at every step). The batch is padded to a multiple of the
device count by repeating its last row, and the padding is dropped from the outputs, so the
results equal the one-device ``jax.vmap``.

On a CPU host, XLA shows one device unless asked for more:
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set before jax is imported) splits the
host into two devices, each running its share of the batch on its own thread.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

__all__ = ["batch_mesh", "batch_sharding", "shard_batch", "sharded_vmap"]


def batch_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh ``("batch",)`` over ``devices`` (default: all of this process's devices)."""
    devices = list(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ValueError("no devices to shard over")
    return Mesh(np.array(devices), ("batch",))


def batch_sharding(devices: Sequence[jax.Device] | None = None) -> NamedSharding:
    """``NamedSharding(batch_mesh(devices), P("batch"))``: leading axis split over the devices."""
    return NamedSharding(batch_mesh(devices), P("batch"))


def _batch_size(tree) -> int:
    sizes = {int(np.shape(x)[0]) for x in jtu.tree_leaves(tree) if np.ndim(x) >= 1}
    if len(sizes) != 1:
        raise ValueError(f"every input needs the same leading (batch) axis, got sizes {sorted(sizes)}")
    return sizes.pop()


def _pad(x, total: int):
    x = np.asarray(x) if not isinstance(x, jax.Array) else x
    extra = total - x.shape[0]
    if extra == 0:
        return x
    xp = jnp if isinstance(x, jax.Array) else np
    return xp.concatenate([x, xp.repeat(x[-1:], extra, axis=0)], axis=0)


def _signature(tree):
    return jtu.tree_structure(tree), tuple((np.shape(x), np.result_type(x)) for x in jtu.tree_leaves(tree))


class ShardedBatch:
    """``fn`` jitted with its batch axis sharded over ``devices`` (see ``shard_batch``)."""

    def __init__(self, fn: Callable, devices: Sequence[jax.Device] | None = None):
        self.fn = fn
        self.sharding = batch_sharding(devices)
        self.devices = list(self.sharding.mesh.devices.flat)
        if len(self.devices) == 1:
            self._jitted = jax.jit(fn)
        else:
            spec = P("batch")
            # check_vma=False: with the varying-axes types, equinox's while loop (inside diffrax) sees
            # its carry's integers change weak type between its trace and its call, and refuses it.
            self._jitted = jax.jit(jax.shard_map(fn, mesh=self.sharding.mesh, in_specs=spec, out_specs=spec,
                                                 check_vma=False))

    @property
    def num_devices(self) -> int:
        return len(self.devices)

    def padded_size(self, n: int) -> int:
        d = self.num_devices
        return -(-n // d) * d

    def place(self, inputs):
        """Pad the batch to a multiple of the device count and put it on the devices."""
        n = _batch_size(inputs)
        total = self.padded_size(n)
        return jtu.tree_map(lambda x: jax.device_put(_pad(x, total), self.sharding), inputs), n

    def lower(self, inputs):
        """Lower (for ``.compile()``) for the shapes and placement of ``inputs``."""
        placed, _ = self.place(inputs)
        return self._jitted.lower(placed)

    def compile(self, inputs) -> "ShardedBatch":
        """Compile ahead of time for the shapes of ``inputs`` (later calls with those shapes run
        the compiled executable; others fall back to ``jax.jit``). Returns ``self``."""
        placed, _ = self.place(inputs)
        self._executable = self._jitted.lower(placed).compile()
        self._signature = _signature(placed)
        return self

    def __call__(self, inputs):
        placed, n = self.place(inputs)
        exe = getattr(self, "_executable", None)
        if exe is not None and _signature(placed) == self._signature:
            out = exe(placed)
        else:
            out = self._jitted(placed)
        if self.padded_size(n) == n:
            return out
        return jtu.tree_map(lambda y: y[:n] if jnp.ndim(y) >= 1 else y, out)


def shard_batch(fn: Callable, devices: Sequence[jax.Device] | None = None) -> ShardedBatch:
    """Wrap a batch function so that its batch axis is split over ``devices`` (default: all of
    this process's devices, ``jax.local_devices()``). ``fn`` takes one pytree of inputs whose
    leaves share the leading batch axis (numpy or jax arrays); the wrapper pads the batch to a
    multiple of the device count, runs ``jax.jit(fn)`` on the sharded inputs and returns the
    outputs without the padding. With one device it is ``jax.jit(fn)``.

    Usable as the Monte Carlo engine's executor:
    ``clx.experiments.run(cfg, out, executor=shard_batch(clx.experiments.batch_function(plan)))``."""
    return ShardedBatch(fn, devices)


def sharded_vmap(fn: Callable, inputs, devices: Sequence[jax.Device] | None = None, *, in_axes=0):
    """``jax.vmap(fn)(*inputs)`` with the batch split over ``devices``. ``inputs``: a tuple of
    positional arguments, every leaf batched on its leading axis (``in_axes=0``)."""
    if in_axes != 0:
        raise NotImplementedError("sharded_vmap batches every input on its leading axis (in_axes=0)")
    inputs = tuple(inputs) if isinstance(inputs, (tuple, list)) else (inputs,)
    return shard_batch(lambda args: jax.vmap(fn)(*args), devices)(inputs)
