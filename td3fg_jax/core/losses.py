"""Losses: TD3 critic, and the actor losses of TD3, TD3fG (decaying BC) and the Q-filter; SAC's
target, actor and temperature losses (RLPD's base learner); plus BC. Also the names of every
metric the updates report.

`Losses` holds one update's choices, apply functions and fixed inputs; its methods are pure,
batch in, (loss, metrics) out. This is where TD3fG differs from TD3: the actor
loss adds c_bc * gamma(t) * MSE(pi(s), generator(s)) and scales the Q term by delta(t).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from td3fg_jax.core import networks

# Every metric name the updates report, declared once: the chunk averages ACTOR_METRICS over actor
# steps (the delayed ones), the rest over critic steps; training.records' CSV columns are built from them.
CRITIC_METRICS = ("critic_loss", "q_mean", "target_mean")
# IBRL only (absent, so nan in the CSVs, elsewhere): the share of the minibatch's bootstrap targets
# that take the frozen generator's proposal, i.e. how much the critic still prefers the generator.
IBRL_METRICS = ("ibrl_generator_share",)
# Every TD3-family actor loss reports these, zero where its method has no such term, so that all
# methods' CSVs have the same columns; SAC adds its entropy terms. Every method with a generator
# also reports how the actor stands against it: bc_mse = MSE(pi(s), G(s)) and generator_preferred =
# the share of the minibatch where the critic prefers the generator's action, Q1(s, G(s)) > Q1(s,
# pi(s)) (NaN where the method has no generator).
ACTOR_LOSS_METRICS = ("actor_loss", "q_pi", "bc_mse", "qfilter_keep", "generator_preferred")
SAC_METRICS = ("entropy", "temperature", "temperature_loss")
ACTOR_METRICS = ACTOR_LOSS_METRICS + SAC_METRICS


def actor_metrics(**values) -> dict:
    """The actor loss's metrics: ACTOR_LOSS_METRICS (zeros for the terms a method lacks, NaN for the
    generator comparison of a method without one) plus any extras."""
    defaults = {name: jnp.zeros(()) for name in ACTOR_LOSS_METRICS}
    return {**defaults, "generator_preferred": jnp.full((), jnp.nan), **values}


# fold_in streams of the target computation's key: the random critic subset, and soft IBRL's draw.
TARGET_SUBSET_STREAM = 2
IBRL_TARGET_STREAM = 1


def subset_members(key, size: int, subset: int):
    """`subset` distinct member indices of an ensemble of `size`, drawn at random (REDQ/RLPD)."""
    return jax.random.choice(key, size, (subset,), replace=False)


def subset_params(ensemble_params, key, subset: int):
    """The parameters of `subset` distinct ensemble members drawn at random (REDQ/RLPD), once per
    batch; all of them, untouched and without randomness, when subset is the ensemble's size."""
    size = jax.tree.leaves(ensemble_params)[0].shape[0]
    if subset >= size:
        return ensemble_params
    members = subset_members(key, size, subset)
    return jax.tree.map(lambda p: p[members], ensemble_params)


def target_q(target_critic_fn, critic_target_params, obs, action, key, subset: int):
    """min over a random subset of target critics of Q'(s, a). `target_critic_fn` evaluates an
    ensemble of `subset` members, so only the chosen members are computed (TD3: both twins)."""
    return jnp.min(target_critic_fn(subset_params(critic_target_params, key, subset), obs, action), axis=0)


def choose_imitation(rl_q, imitation_q, key, mode: str, beta):
    """IBRL's choice between proposals: True where the imitation proposal is taken.
    hard: the higher Q wins (ties go to RL); soft: P(imitation) = softmax(beta * [Q_rl, Q_il])[1]."""
    if mode == "hard":
        return imitation_q > rl_q
    p_imitation = jax.nn.sigmoid(beta * (imitation_q - rl_q))
    return jax.random.uniform(key, rl_q.shape) < p_imitation


@dataclasses.dataclass(frozen=True)
class Losses:
    """The losses of one update, as methods of ~5 arguments: what varies between an update's loss
    calls (parameters being differentiated, the batch, a key) is passed; the rest is held here.

    Held: the static choices (which BC term, IBRL mode, the target's ensemble subset, the critic
    loss's reduction over members, SAC's entropy backup), the apply functions (`nets`, an
    agent.Networks already normalised by the state's observation statistics), and what no step of
    the update changes: the traced hyperparameters, the schedule weights at this env step, the
    frozen generator's parameters and SAC's temperature. agent.Algorithm.losses builds it."""

    nets: Any  # agent.Networks: actor, critic, generator, gaussian (SAC), target_critic (subset ensemble)
    hp: Any  # config.Hparams as arrays
    weights: Any = None  # schedules.Weights at the update's env step
    generator: Any = None  # the frozen generator's parameters (None when unused)
    temperature: Any = None  # SAC's entropy temperature, constant within an update
    bc_mode: str = "none"  # none | decay (TD3fG) | qfilter
    ibrl: str = "none"  # none | hard | soft
    target_subset: int = 2  # target critics the min runs over (TD3: both twins)
    critic_reduction: str = "sum"  # over members: sum (the reference TD3) or mean (RLPD's SAC)
    backup_entropy: bool = True  # SAC: subtract temperature log pi from the bootstrap
    normalize_q: bool = False  # the actor's Q term over the batch's mean |Q| (TD3+BC's lambda)
    imitate: Any = None  # a traced bool with generator_warmup: the actor's loss is MSE(pi, pi_BC) alone

    def target_critic_fn(self):
        return self.nets.target_critic or self.nets.critic

    def smoothed_next_action(self, actor_params, next_obs, key):
        """TD3's target policy smoothing: clip(pi(s') + clip(noise, -c, c), -1, 1)."""
        hp = self.hp
        next_action = self.nets.actor(actor_params, next_obs)
        smoothing = jnp.clip(hp.target_noise * jax.random.normal(key, next_action.shape),
                             -hp.target_noise_clip, hp.target_noise_clip)
        return jnp.clip(next_action + smoothing, -1.0, 1.0)

    def td3_target(self, critic_target, actor_target, batch, key):
        """y = r + discount * (1 - terminated) * min_i Q'_i(s', clip(pi'(s') + clipped noise)) -> (y, metrics).

        IBRL ('hard' or 'soft'): the bootstrap uses whichever of the RL proposal and the frozen
        generator's proposal pi_BC(s') has the higher target Q (or a Boltzmann draw between them);
        its metrics say how often that was the generator's (IBRL_METRICS; none otherwise).
        With a larger ensemble, the min runs over `target_subset` members drawn at random."""
        hp = self.hp
        next_action = self.smoothed_next_action(actor_target, batch.next_obs, key)
        next_q = target_q(self.target_critic_fn(), critic_target, batch.next_obs, next_action,
                          jax.random.fold_in(key, TARGET_SUBSET_STREAM), self.target_subset)
        metrics = {}
        if self.ibrl != "none":
            imitation_q = jnp.min(self.nets.critic(critic_target, batch.next_obs,
                                                   self.nets.generator(self.generator, batch.next_obs)), axis=0)
            use_imitation = choose_imitation(next_q, imitation_q, jax.random.fold_in(key, IBRL_TARGET_STREAM),
                                             self.ibrl, hp.ibrl_beta)
            next_q = jnp.where(use_imitation, imitation_q, next_q)
            metrics["ibrl_generator_share"] = jnp.mean(use_imitation.astype(jnp.float32))
        # Truncated transitions keep terminated = 0, so they bootstrap through the time limit.
        return batch.reward + hp.discount * (1.0 - batch.terminated) * next_q, metrics

    def sac_target(self, critic_target, actor, batch, key):
        """y = r + discount (1 - terminated) [min_{subset} Q'(s', a') - temperature log pi(a'|s')], a' ~ pi(s').
        The next action comes from the current actor (SAC has no actor target)."""
        sample_key, subset_key = jax.random.split(key)
        mean, log_std = self.nets.gaussian(actor, batch.next_obs)
        next_action, next_log_prob = networks.tanh_gaussian_sample(mean, log_std, sample_key)
        next_q = target_q(self.target_critic_fn(), critic_target, batch.next_obs, next_action, subset_key,
                          self.target_subset)
        if self.backup_entropy:
            next_q = next_q - self.temperature * next_log_prob
        return batch.reward + self.hp.discount * (1.0 - batch.terminated) * next_q

    def critic(self, critic_params, target, batch):
        """Each member's MSE to the shared target, summed over the members (the reference TD3) or
        averaged over them (RLPD's SAC)."""
        q = self.nets.critic(critic_params, batch.obs, batch.action)  # (members, B)
        per_member = jnp.mean((q - jax.lax.stop_gradient(target)[None]) ** 2, axis=1)
        loss = jnp.sum(per_member) if self.critic_reduction == "sum" else jnp.mean(per_member)
        return loss, {"critic_loss": loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(target)}

    def joint_critic(self, critic_params, actor_params, batch, key):
        """CrossQ (Bhatt et al., 2024): no target networks. The next action is the current actor's in
        inference mode, with TD3's clipped smoothing noise; Q(s, a) and Q(s', a') come from one
        training-mode forward pass over both halves stacked, so BatchRenorm normalises them with the
        same statistics; y = r + discount (1 - terminated) min_i Q_i(s', a') without gradient (the min
        over a random critic_target_subset of the members when that is fewer than all).
        -> (loss, (metrics, the critics' updated running statistics))."""
        hp = self.hp
        next_action = self.smoothed_next_action(actor_params, batch.next_obs, key)
        both_q, critic_stats = self.nets.critic_train(critic_params, jnp.concatenate([batch.obs, batch.next_obs]),
                                                      jnp.concatenate([batch.action, next_action]))
        q, next_q = jnp.split(both_q, 2, axis=1)  # (members, B) each
        members = next_q.shape[0]
        if self.target_subset < members:  # the min over a random subset of the critics, as td3_target's
            next_q = next_q[subset_members(jax.random.fold_in(key, TARGET_SUBSET_STREAM), members, self.target_subset)]
        next_q = jax.lax.stop_gradient(jnp.min(next_q, axis=0))
        # Truncated transitions keep terminated = 0, so they bootstrap through the time limit.
        target = batch.reward + hp.discount * (1.0 - batch.terminated) * next_q
        loss = jnp.sum(jnp.mean((q - target[None]) ** 2, axis=1))
        return loss, ({"critic_loss": loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(target)}, critic_stats)

    def actor(self, actor_params, critic_params, batch):
        """The actor loss (see actor_with_stats) -> (loss, metrics)."""
        loss, (metrics, _) = self.actor_with_stats(actor_params, critic_params, batch)
        return loss, metrics

    def actor_with_stats(self, actor_params, critic_params, batch):
        """TD3: -mean Q1(s, pi(s)). TD3fG ('decay'): c_bc gamma(t) MSE(pi, pi_BC) - delta(t) mean Q1.
        Q-filter: per-sample BC where Q1(s, pi_BC(s)) > Q1(s, pi(s)), plus -mean Q1, no decaying weights.
        -> (loss, (metrics, the actor's updated BatchRenorm statistics, or None)): a BatchRenorm actor
        runs in training mode here; the critic is always read in inference mode."""
        hp, weights = self.hp, self.weights
        if self.nets.actor_train is not None:
            action, actor_stats = self.nets.actor_train(actor_params, batch.obs)
        else:
            action, actor_stats = self.nets.actor(actor_params, batch.obs), None
        q1 = self.nets.critic(critic_params, batch.obs, action)[0]
        metrics = {"q_pi": jnp.mean(q1)}
        # TD3+BC's lambda: the Q term divided by the batch's mean |Q| (no gradient), so that it is
        # about 1 in size on any env and reward scale and c_bc means the same everywhere
        q_term = jnp.mean(q1) / jax.lax.stop_gradient(jnp.mean(jnp.abs(q1)) + 1e-8) if self.normalize_q else jnp.mean(q1)
        if self.generator is not None:
            reference = jax.lax.stop_gradient(self.nets.generator(self.generator, batch.obs))  # the generator is frozen
            per_sample_mse = jnp.mean((action - reference) ** 2, axis=-1)
            q_reference = self.nets.critic(critic_params, batch.obs, reference)[0]
            prefers_generator = jax.lax.stop_gradient((q_reference > q1).astype(jnp.float32))
            metrics.update(bc_mse=jax.lax.stop_gradient(jnp.mean(per_sample_mse)),
                           generator_preferred=jnp.mean(prefers_generator))
        if self.bc_mode == "none":
            loss = -q_term
        elif self.bc_mode == "decay":
            loss = hp.c_bc * weights.gamma * jnp.mean(per_sample_mse) - weights.delta * q_term
        elif self.bc_mode == "qfilter":
            loss = hp.qfilter_bc_weight * jnp.mean(prefers_generator * per_sample_mse) - q_term
            metrics["qfilter_keep"] = jnp.mean(prefers_generator)
        else:
            raise ValueError(f"unknown bc_loss mode {self.bc_mode!r}")
        if self.imitate is not None:  # the generator warm-up: the actor follows the generator, the critic learns
            loss = jnp.where(self.imitate, jnp.mean(per_sample_mse), loss)
        return loss, (actor_metrics(**metrics, actor_loss=loss), actor_stats)

    def sac_actor(self, actor_params, critic_params, batch, key):
        """SAC as RLPD: mean(temperature log pi(a|s) - mean over the ensemble of Q(s, a)), a ~ pi(s).
        With bc_mode='decay' (TD3fG on SAC), the Q term is scaled by delta(t) and
        c_bc gamma(t) MSE(tanh(mean), pi_BC(s)) is added."""
        mean, log_std = self.nets.gaussian(actor_params, batch.obs)
        action, log_prob = networks.tanh_gaussian_sample(mean, log_std, key)
        q = jnp.mean(self.nets.critic(critic_params, batch.obs, action), axis=0)
        entropy = -jnp.mean(log_prob)
        q_weight, bc_term, bc_mse = 1.0, 0.0, jnp.zeros(())
        if self.bc_mode == "decay":
            reference = jax.lax.stop_gradient(self.nets.generator(self.generator, batch.obs))
            bc_mse = jnp.mean((jnp.tanh(mean) - reference) ** 2)
            q_weight, bc_term = self.weights.delta, self.hp.c_bc * self.weights.gamma * bc_mse
        loss = jnp.mean(jax.lax.stop_gradient(self.temperature) * log_prob - q_weight * q) + bc_term
        return loss, actor_metrics(actor_loss=loss, q_pi=jnp.mean(q), bc_mse=bc_mse, entropy=entropy)


def temperature_loss(log_temperature, entropy, target_entropy):
    """temperature (H - H_target): descending it raises the temperature when the entropy H is below target."""
    temperature = jnp.exp(log_temperature)
    return temperature * (jax.lax.stop_gradient(entropy) - target_entropy)


def bc_loss(params, obs, demo_action, actor_fn, mask=None):
    """MSE between the policy and demonstrated actions, averaged over valid samples and action dims."""
    per_sample = jnp.mean((actor_fn(params, obs) - demo_action) ** 2, axis=-1)
    if mask is None:
        return jnp.mean(per_sample)
    return jnp.sum(per_sample * mask) / jnp.maximum(jnp.sum(mask), 1.0)
