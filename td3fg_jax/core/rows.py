"""What the vmapped axis holds and where it lives: `Rows` (one seed and one set of traced
hyperparameters per row), seed groups, the row sharding over devices and processes, placing
arrays on it and gathering them back to the host."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from td3fg_jax.core.settings import Config, ConfigError, Hparams


@dataclasses.dataclass(frozen=True)
class Rows:
    """What the vmapped axis holds: one (seed, traced hyperparameters) pair per row.
    A run's rows are its seeds; a sweep's are every traced combination times every seed."""

    seeds: tuple
    hparams: tuple

    @classmethod
    def for_run(cls, config: Config, hparams: Hparams) -> "Rows":
        return cls(seeds=tuple(config.seed + i for i in range(config.seeds)), hparams=(hparams,) * config.seeds)

    def __len__(self) -> int:
        return len(self.seeds)

    def keys(self) -> jnp.ndarray:
        return jnp.stack([jax.random.PRNGKey(seed) for seed in self.seeds])

    def stacked_hparams(self) -> Hparams:
        return jax.tree.map(lambda *values: np.asarray(values, np.float32), *self.hparams)


def row_sharding(count: int):
    """Shard the row axis over every device (all hosts' under jax.distributed) when it divides evenly;
    else keep one device."""
    devices = jax.devices() if jax.process_count() > 1 else jax.local_devices()
    if len(devices) > 1 and count % len(devices) == 0:
        mesh = jax.sharding.Mesh(np.array(devices), ("rows",))
        return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("rows"))
    return jax.sharding.SingleDeviceSharding(devices[0])


def seed_group_size(config: Config, sharding) -> int:
    """Rows per vmap group (0 = all), checked against where the rows live."""
    if config.seed_group > 0 and not isinstance(sharding, jax.sharding.SingleDeviceSharding):
        raise ConfigError(f"seed_group={config.seed_group} needs the rows on one device; with the rows sharded "
                          "over several devices use seed_group=0")
    return config.seed_group


def place_rows(tree, sharding):
    """Put arrays on the row sharding. Under jax.distributed, each process supplies its own shards
    (every process holds the same full values, so each slices out what it addresses)."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def place(leaf):
        if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
            host = np.asarray(multihost_utils.process_allgather(leaf, tiled=True))  # e.g. a restored generator
        else:
            host = np.asarray(leaf)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree.map(place, tree)


def gather(tree):
    """Host copies of (possibly multi-host) arrays: every process gets every row."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return multihost_utils.process_allgather(tree, tiled=True)
