"""Replay buffer as pure functions (init, add, sample) over a state dataclass, usable inside jit.

The online part is a fixed-capacity ring. An optional demo region holds demonstration
transitions that are never overwritten (DDPGfD, the replay ablation, RLPD); `sample` draws each
batch element from it with probability `demo_ratio` (or the stored proportion when demo_ratio
is -1), or with `exact=True` takes exactly round(ratio * batch) rows from it (RLPD's symmetric
sampling).
"""
import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Transition:
    obs: jnp.ndarray
    action: jnp.ndarray
    reward: jnp.ndarray
    next_obs: jnp.ndarray  # the true next observation, before any auto-reset
    terminated: jnp.ndarray  # 1.0 only for real termination; time-limit truncation stays 0
    truncated: jnp.ndarray  # kept for diagnostics; the critic never reads it


@flax.struct.dataclass
class BufferState:
    online: Transition
    position: jnp.ndarray  # next write index
    size: jnp.ndarray  # filled online slots
    demo: Transition | None  # permanent region, or None when the run keeps no demos in replay
    demo_size: jnp.ndarray


def empty_transitions(capacity: int, obs_size: int, action_size: int) -> Transition:
    zeros = lambda *shape: jnp.zeros((capacity, *shape), jnp.float32)
    return Transition(obs=zeros(obs_size), action=zeros(action_size), reward=zeros(), next_obs=zeros(obs_size),
                      terminated=zeros(), truncated=zeros())


def init(capacity: int, obs_size: int, action_size: int, demo: Transition | None = None,
         demo_size=0, demo_capacity: int = 0) -> BufferState:
    """An empty ring. `demo` (padded to its capacity, `demo_size` real rows) fills the permanent region."""
    if demo is None:
        demo_region = empty_transitions(demo_capacity, obs_size, action_size) if demo_capacity else None
    else:
        demo_region = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), demo)
    return BufferState(online=empty_transitions(capacity, obs_size, action_size),
                       position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32),
                       demo=demo_region, demo_size=jnp.asarray(demo_size, jnp.int32))


def add(state: BufferState, batch: Transition) -> BufferState:
    """Write a batch (leading axis n) at the ring's head, overwriting the oldest entries."""
    capacity = state.online.reward.shape[0]
    n = batch.reward.shape[0]
    index = (state.position + jnp.arange(n)) % capacity
    online = jax.tree.map(lambda stored, new: stored.at[index].set(new.astype(stored.dtype)), state.online, batch)
    return state.replace(online=online, position=(state.position + n) % capacity,
                         size=jnp.minimum(state.size + n, capacity))


def sample(state: BufferState, key, batch_size: int, demo_ratio, exact: bool = False) -> Transition:
    online_key, demo_key, choice_key = jax.random.split(key, 3)
    online_index = jax.random.randint(online_key, (batch_size,), 0, jnp.maximum(state.size, 1))
    batch = jax.tree.map(lambda x: x[online_index], state.online)
    if state.demo is None:
        return batch
    demo_index = jax.random.randint(demo_key, (batch_size,), 0, jnp.maximum(state.demo_size, 1))
    demo_batch = jax.tree.map(lambda x: x[demo_index], state.demo)
    demo_count = state.demo_size.astype(jnp.float32)
    proportional = demo_count / jnp.maximum(demo_count + state.size.astype(jnp.float32), 1.0)
    p_demo = jnp.where(demo_ratio < 0, proportional, demo_ratio) * (state.demo_size > 0)
    if exact:
        from_demo = jnp.arange(batch_size) < jnp.round(p_demo * batch_size)
    else:
        from_demo = jax.random.uniform(choice_key, (batch_size,)) < p_demo
    pick = lambda d, o: jnp.where(from_demo.reshape((-1,) + (1,) * (d.ndim - 1)), d, o)
    return jax.tree.map(pick, demo_batch, batch)
