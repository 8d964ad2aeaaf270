"""td3fg_jax: TD3fG and its baselines, jitted end to end on Brax MJX.

From Python (the same keys as the command line):

    import td3fg_jax
    trainer, history = td3fg_jax.train(env="halfcheetah", method="td3fg", seeds=5, total_steps=50_000)
    policy, env = td3fg_jax.load_policy(trainer.config.run.run_dir)   # policy(obs) -> action, jitted

`td3fg_jax.train` runs `python -m td3fg_jax.run` with keyword settings; the loop itself is
`td3fg_jax.training.trainer` (`Trainer`, ...). Both import the package's modules on first use, so that
`import td3fg_jax` stays light.
"""
__version__ = "0.1.0"


def load_policy(run_dir: str, seed: int = -1, policy: str = "actor"):
    """(Policy, env) of a run's latest actor, of its frozen generator (`policy="generator"`), or of the
    hybrid of the two (`policy="hybrid"`: at each step the action the critic prefers), for seed
    `seed` (-1: the run's first). The Policy is callable (`policy(obs)`, batched or not) and
    has `act(obs)` and `episode_returns(key, episodes)`; see td3fg_jax.policy.Policy. Works on run
    folders and on a sweep's combination folders."""
    from td3fg_jax import policy as policies

    loaded = policies.load(run_dir, seed, policy)
    return loaded, loaded.env


def train(**settings):
    """`td3fg_jax.train(env="halfcheetah", seeds=5, actor_hidden=(64, 64), ...)`: the keys of
    `python -m td3fg_jax.run`, as Python values; returns (trainer, metric history). The loop itself
    is td3fg_jax.training.trainer (`Trainer`, `trainer.train(config, hparams)`, which does not render)."""
    from td3fg_jax import parser, run
    from td3fg_jax.training import config_file

    return run.train_and_render(*config_file.resolve(parser.keyword_overrides(settings)))
