"""The trainer's reductions over all devices of a run, in one place: JAX's collectives over the
mesh axis, or (the processes of one host, one device each) one shared-memory exchange per
reduction point (:mod:`parkour.common.shm`).

A reduction point takes four groups of pytrees and returns them reduced over the devices d:

    mean:   x -> (1 / D) sum_d x_d              (lax.pmean)
    sum:    x -> sum_d x_d                      (lax.psum)
    stack:  x [...] -> [D, ...], x_d in row d   (lax.all_gather)
    tiled:  x [n, ...] -> [D * n, ...]          (lax.all_gather, tiled)

Over the mesh each group is its own collective (XLA orders and fuses them). Between host
processes all four travel in ONE exchange: a process's callbacks run in the order its program
reaches them, and two independent exchanges could be reached in another order by the peer (each
would wait for the other's). Every point of the trainer therefore makes one call, and the points
follow each other by data dependence (the advantage statistics before the loss, the gradient
after it, the iteration's statistics after the update), so every process makes the same
exchanges in the same order. With two processes the host sums are x_0 + x_1, bit for bit the
mesh's psum (IEEE addition of two numbers commutes); with more, the order may differ in the
last bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import io_callback

from parkour.common.shm import Exchange

AXIS = "data"
"""The mesh axis the envs are split over (one owner: the trainer imports it from here)."""

GROUPS = ("mean", "sum", "stack", "tiled")


@dataclass(frozen=True)
class AxisCollectives:
    """JAX's collectives over the mesh axis (one process, or any multi-host run)."""

    def reduce(self, mean: Any = None, sum: Any = None, stack: Any = None,  # noqa: A002
               tiled: Any = None, after: Any = None) -> dict[str, Any]:
        """{"mean", "sum", "stack", "tiled"}: each given group reduced (module docstring);
        ``after`` (values the host exchange must wait for) is not needed here: XLA orders the
        collectives of every device alike."""
        ops = {"mean": lambda x: jax.lax.pmean(x, AXIS), "sum": lambda x: jax.lax.psum(x, AXIS),
               "stack": lambda x: jax.lax.all_gather(x, AXIS),
               "tiled": lambda x: jax.lax.all_gather(x, AXIS, tiled=True)}
        groups = {"mean": mean, "sum": sum, "stack": stack, "tiled": tiled}
        return {g: jax.tree.map(ops[g], tree) for g, tree in groups.items()}

    def pmean(self, tree: Any) -> Any:
        return self.reduce(mean=tree)["mean"]


@dataclass(frozen=True)
class HostCollectives:
    """One shared-memory exchange per reduction point between the processes of one host, each
    with one device (process index = device index of the mesh)."""

    exchange: Exchange = field(compare=False)

    @property
    def size(self) -> int:
        return self.exchange.size

    def reduce(self, mean: Any = None, sum: Any = None, stack: Any = None,  # noqa: A002
               tiled: Any = None, after: Any = None) -> dict[str, Any]:
        """As :meth:`AxisCollectives.reduce`, in one exchange; one entry of every leaf of
        ``after`` travels with it (and is dropped), so the exchange waits for them: e.g. the
        update's results, which the iteration's statistics do not otherwise depend on."""
        groups = {"mean": mean, "sum": sum, "stack": stack, "tiled": tiled}
        leaves, treedef = jax.tree.flatten(groups)
        if not leaves:
            return groups
        deps = [_to_f32(x).reshape(-1)[:1] for x in jax.tree.leaves(after)]
        flat = jnp.concatenate([_to_f32(x).reshape(-1) for x in leaves] + deps)  # [n]
        rows = io_callback(self._gather, jax.ShapeDtypeStruct((self.size, flat.shape[0]),
                                                              jnp.float32), flat)  # [P, n]
        out, start = [], 0
        for x in leaves:
            size = int(np.prod(x.shape))
            every = _from_f32(rows[:, start:start + size], x.dtype).reshape(self.size, *x.shape)
            out.append(every)  # [P, ...]
            start += size
        got = jax.tree.unflatten(treedef, out)
        tile = lambda e: e.reshape(self.size * e.shape[1], *e.shape[2:])  # [P, n, ..] -> [P n, ..]
        return {"mean": jax.tree.map(lambda e: jnp.mean(e, axis=0), got["mean"]),
                "sum": jax.tree.map(lambda e: jnp.sum(e, axis=0), got["sum"]),
                "stack": got["stack"], "tiled": jax.tree.map(tile, got["tiled"])}

    def pmean(self, tree: Any) -> Any:
        return self.reduce(mean=tree)["mean"]

    def _gather(self, flat: np.ndarray) -> np.ndarray:
        return self.exchange.all_gather(np.asarray(flat))


Collectives = AxisCollectives | HostCollectives


def _to_f32(x: jax.Array) -> jax.Array:
    """float32 as is; 32-bit integers bit-cast (exact); bool and narrower types converted."""
    if x.dtype == jnp.float32:
        return x
    if x.dtype in (jnp.int32, jnp.uint32):
        return jax.lax.bitcast_convert_type(x, jnp.float32)
    return x.astype(jnp.float32)


def _from_f32(x: jax.Array, dtype: Any) -> jax.Array:
    if dtype == jnp.float32:
        return x
    if dtype in (jnp.int32, jnp.uint32):
        return jax.lax.bitcast_convert_type(x, dtype)
    return x.astype(dtype)
