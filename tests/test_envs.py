"""Time-limit truncation is not termination, and the stored next_obs is the pre-reset one."""
import os

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from probes import Counter, TwoStep, leaves, small

from td3fg_jax import config as C, parser
from td3fg_jax.config import ConfigError
from td3fg_jax.core import envs
from td3fg_jax.training import trainer as train


def run(env, steps, episode_length):
    state = envs.reset(env, jax.random.PRNGKey(0))
    step = jax.jit(lambda s: envs.step(env, s, jnp.zeros(env.action_size), episode_length))
    rows = []
    for _ in range(steps):
        obs = float(state.obs[0])
        state, result = step(state)
        rows.append((obs, float(result.next_obs[0]), float(result.terminated), float(result.truncated),
                     float(state.obs[0])))
    return rows


def test_truncation_keeps_true_next_obs_and_is_not_termination():
    rows = run(Counter(), 7, episode_length=3)
    # (obs, next_obs, terminated, truncated, obs after auto-reset)
    assert rows[2] == (2.0, 3.0, 0.0, 1.0, 0.0)  # truncated at the limit: next_obs 3, not the reset obs 0
    assert rows[5] == (2.0, 3.0, 0.0, 1.0, 0.0)
    assert all(r[2] == 0.0 for r in rows)
    assert [r[3] for r in rows] == [0, 0, 1, 0, 0, 1, 0]


def test_termination_before_the_limit():
    rows = run(TwoStep(), 4, episode_length=100)
    assert [r[2] for r in rows] == [0.0, 1.0, 0.0, 1.0]
    assert [r[3] for r in rows] == [0.0, 0.0, 0.0, 0.0]
    assert rows[1][1] == 2.0 and rows[1][4] == 0.0  # terminal next_obs kept; the env auto-reset


def test_termination_on_the_last_step_is_termination():
    rows = run(TwoStep(), 2, episode_length=2)
    assert rows[1][2:4] == (1.0, 0.0)


def test_unknown_env_suggests_names():
    import pytest

    from td3fg_jax.config import ConfigError

    with pytest.raises(ConfigError, match="Did you mean: walker2d"):
        envs.make("walker")


def test_auto_reset_draws_fresh_initial_states():
    env = envs.make("pointmass")
    state = envs.reset(env, jax.random.PRNGKey(0))
    step = jax.jit(lambda s: envs.step(env, s, jnp.zeros(2), 2))
    starts = []
    for _ in range(3):
        starts.append(np.asarray(state.obs[:2]))
        state, _ = step(state)
        state, _ = step(state)
    assert not np.allclose(starts[0], starts[1]) and not np.allclose(starts[1], starts[2])


def select_reference_step(env, state, action, episode_length):
    """The auto-reset as a select between the stepped state and a fresh one, computed every step:
    what envs.step did before its reset moved into a loop of 0 or 1 trips."""
    physics, next_obs, reward, terminated = env.step(state.physics, action)
    steps = state.steps + 1
    terminated = terminated.astype(jnp.float32)
    truncated = jnp.logical_and(steps >= episode_length, terminated == 0).astype(jnp.float32)
    fresh = envs.reset(env, state.key)
    carried = envs.EnvState(physics=physics, obs=next_obs.astype(jnp.float32), steps=steps, key=fresh.key)
    over = jnp.maximum(terminated, truncated) > 0
    return jax.tree.map(lambda a, b: jnp.where(over, a, b), fresh, carried), (next_obs, reward, terminated, truncated)


def test_auto_reset_loop_equals_a_select_between_stepped_and_fresh_states_bitwise():
    """Vmapped envs whose episodes end at different steps (random actions on pointmass terminate
    some, the time limit truncates the rest): bitwise the states of the select. (On MJX, XLA fuses
    the reset's forward pass differently inside the loop, so there the accelerations and the forces
    behind them differ slightly (qacc by up to 2e-5) while observations, positions, velocities, clocks and keys
    stay bitwise equal: benchmarks/HISTORY.md, row 20. Not tested here: two MJX compiles cost a minute.)"""
    env, count, episode_length, steps = envs.make("pointmass"), 16, 9, 30
    states = jax.vmap(lambda k: envs.reset(env, k))(jax.random.split(jax.random.PRNGKey(1), count))
    actions = 3.0 * jax.random.normal(jax.random.PRNGKey(2), (steps, count, env.action_size))
    ours = jax.jit(jax.vmap(lambda s, a: envs.step(env, s, a, episode_length)))
    reference = jax.jit(jax.vmap(lambda s, a: select_reference_step(env, s, a, episode_length)))
    a, b, resets = states, states, 0
    for action in actions:
        a, result = ours(a, action)
        b, expected = reference(b, action)
        assert jax.tree.structure(a) == jax.tree.structure(b)
        assert all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))
        assert all(np.array_equal(x, y) for x, y in zip(
            leaves((result.next_obs, result.reward, result.terminated, result.truncated)), leaves(expected)))
        resets += int(np.sum(np.maximum(result.terminated, result.truncated)))
    assert 0 < resets < count * steps  # some episodes ended, not all at every step


class CountingResets(Counter):
    """Counter whose reset reports each time it runs, to the host."""
    calls = 0

    def reset(self, key):
        jax.debug.callback(self.count)
        return super().reset(key)

    @classmethod
    def count(cls):
        cls.calls += 1


def test_auto_reset_runs_the_env_reset_only_when_an_episode_ends():
    env = CountingResets()
    state = envs.reset(env, jax.random.PRNGKey(0))
    CountingResets.calls = 0
    body = lambda s, _: (envs.step(env, s, jnp.zeros(1), 3)[0], None)
    jax.block_until_ready(jax.jit(lambda s: jax.lax.scan(body, s, None, length=7)[0])(state))
    jax.effects_barrier()
    assert CountingResets.calls == 2  # at steps 3 and 6, not on all 7 steps


@pytest.mark.parametrize("name", [n for n in C.BRAX_ENVS if n not in ("ant", "walker2d", "halfcheetah")])
def test_every_brax_env_is_made_by_name_with_its_sizes(name):
    if name == "swimmer":  # Brax has no MJX swimmer: a clear error, and the other backend works
        with pytest.raises(ConfigError, match="refuses backend=mjx.*try backend=generalized"):
            envs.make(name)
        env = envs.make(name, "generalized")
    else:
        env = envs.make(name)
    assert env.observation_size > 0 and env.action_size > 0


def test_a_short_training_chunk_on_a_newly_supported_brax_env():  # not heavy: it runs after test_render's run
    """One chunk of TD3 on inverted_pendulum (the cheapest of the new MJX envs to compile), with
    its terminations: the same auto-reset and evaluation as the three main envs."""
    # test_render.py's run, so that whichever runs second loads these programs from the compilation cache
    config, hparams = small("env=inverted_pendulum", "episode_length=60", "eval_every=200", "total_steps=200",
                            "checkpoint_every=200", "warmup_steps=100", "eval_episodes=1")
    trainer = train.Trainer.build(config, hparams)
    metrics = trainer.run_chunk(0)
    assert metrics["train_episodes"][0] > 0 and np.isfinite(metrics["critic_loss"][0])
    assert np.isfinite(trainer.eval_returns(0)).all()


class _StandInPlayground:
    """What MuJoCo Playground's registry.load returns, reduced to its interface: a Brax-like
    state (obs, reward, done) from reset(key) and step(state, action)."""

    observation_size, action_size = 3, 1

    def reset(self, key):
        return _PlaygroundState(obs=jnp.zeros(3), reward=jnp.zeros(()), done=jnp.zeros(()), t=jnp.zeros(()))

    def step(self, state, action):
        t = state.t + 1
        return _PlaygroundState(obs=jnp.full(3, t), reward=-jnp.sum(action ** 2), done=(t >= 7).astype(jnp.float32),
                                t=t)


@flax.struct.dataclass
class _PlaygroundState:
    obs: jnp.ndarray
    reward: jnp.ndarray
    done: jnp.ndarray
    t: jnp.ndarray


def test_playground_adapter_keeps_termination_and_truncation_apart():
    env = envs.PlaygroundEnv("StandIn", load=lambda task: _StandInPlayground())
    assert env.name == "playground:StandIn" and (env.observation_size, env.action_size) == (3, 1)
    state = envs.reset(env, jax.random.PRNGKey(0))
    step = jax.jit(lambda s, a: envs.step(env, s, a, episode_length=5))
    results = []
    for _ in range(5):
        state, result = step(state, jnp.ones(1))
        results.append(result)
    assert [float(r.truncated) for r in results] == [0, 0, 0, 0, 1]  # the time limit, not the task, ended it
    assert float(results[-1].next_obs[0]) == 5.0 and float(state.obs[0]) == 0.0  # pre-reset obs, then reset
    long = jax.jit(lambda s, a: envs.step(env, s, a, episode_length=50))
    state = envs.reset(env, jax.random.PRNGKey(0))
    for _ in range(7):
        state, result = long(state, jnp.ones(1))
    assert float(result.terminated) == 1.0 and float(result.truncated) == 0.0


def test_playground_names_are_checked_and_the_extra_is_named():
    assert parser.parse_overrides(["env=playground:CheetahRun"])["env"] == "playground:CheetahRun"
    try:
        import mujoco_playground  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match=r"pip install -e '.\[playground\]'"):
            envs.make("playground:CheetahRun")
    else:
        with pytest.raises(ConfigError, match="Did you mean: playground:CheetahRun"):
            envs.make("playground:CheetahRunn")


@pytest.mark.skipif(os.environ.get("TD3FG_PLAYGROUND_TEST") != "1",
                    reason="compiles a MuJoCo Playground task for minutes; TD3FG_PLAYGROUND_TEST=1 runs it")
def test_a_short_training_chunk_on_a_playground_task():
    pytest.importorskip("mujoco_playground")
    config, hparams = small("env=playground:CheetahRun", "episode_length=100", "eval_every=200", "total_steps=200",
                            "checkpoint_every=200", "warmup_steps=100", "eval_episodes=1")
    trainer = train.Trainer.build(config, hparams)
    metrics = trainer.run_chunk(0)
    assert metrics["train_episodes"][0] > 0 and np.isfinite(metrics["critic_loss"][0])
    assert np.isfinite(trainer.eval_returns(0)).all()
