"""Networks: the paper's tanh MLP actor and generator, an ensemble of ReLU critics fused on a leading
axis (2 = TD3's twins; RLPD uses 10, with LayerNorm), and SAC's tanh-Gaussian actor."""
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


@jax.custom_vjp
def bf16_matmul(x, kernel):
    """x @ kernel with both operands rounded to bf16, accumulated and returned in f32.

    The backward pass is written out because JAX's own rule for a bf16 dot casts each cotangent
    back to its operand's dtype: the weight and input gradients came out rounded to bf16 too
    (about 0.3% relative error on every gradient entering Adam). Here the gradients are f32
    products of the f32 cotangent with the rounded operands: the exact gradient of the rounded
    forward pass, with the rounding passed straight through."""
    return _bf16_matmul_forward(x, kernel)[0]


def _bf16_matmul_forward(x, kernel):
    x16, kernel16 = x.astype(jnp.bfloat16), kernel.astype(jnp.bfloat16)
    y = jax.lax.dot_general(x16, kernel16, (((x.ndim - 1,), (0,)), ((), ())), preferred_element_type=jnp.float32)
    return y, (x16, kernel16)


def _bf16_matmul_backward(residuals, g):
    x16, kernel16 = residuals
    x_rounded, kernel_rounded = x16.astype(jnp.float32), kernel16.astype(jnp.float32)
    dx = jnp.matmul(g, kernel_rounded.T)
    dkernel = jnp.matmul(x_rounded.reshape(-1, x16.shape[-1]).T, g.reshape(-1, g.shape[-1]))
    return dx, dkernel


bf16_matmul.defvjp(_bf16_matmul_forward, _bf16_matmul_backward)


def _bf16_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kwargs):
    """nn.Dense's dot_general hook: Dense contracts the input's last axis with the kernel's first."""
    if tuple(map(tuple, dimension_numbers[0])) != ((lhs.ndim - 1,), (0,)) or any(dimension_numbers[1]):
        raise ValueError(f"bf16 matmuls support Dense's x @ kernel only, not dimension numbers {dimension_numbers}")
    return bf16_matmul(lhs, rhs)


def dense(features: int, matmul_dtype: str = "float32", **kwargs) -> nn.Dense:
    """A Dense layer with f32 parameters; with matmul_dtype='bfloat16' its matmul runs on bf16
    operands (the CPU's matrix units), accumulating in f32."""
    if matmul_dtype == "bfloat16":
        return nn.Dense(features, dot_general=_bf16_dot_general, **kwargs)
    return nn.Dense(features, **kwargs)


def hidden_layers(x, hidden: Sequence[int], activation, matmul_dtype: str, layernorm: bool = False):
    """The MLP trunk every network shares: Dense (-> LayerNorm) -> activation per hidden width.
    Called inside a module's compact method, so its layers are that module's (Dense_0, ...)."""
    for width in hidden:
        x = dense(width, matmul_dtype)(x)
        if layernorm:
            x = nn.LayerNorm()(x)
        x = activation(x)
    return x


class Actor(nn.Module):
    """Deterministic policy in [-1, 1]^A; also used for the BC generator."""

    hidden: Sequence[int]
    action_size: int
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs):
        x = hidden_layers(obs, self.hidden, nn.tanh, self.matmul_dtype)
        return nn.tanh(dense(self.action_size, self.matmul_dtype)(x))


class Critic(nn.Module):
    """Q(s, a) for one critic; `CriticEnsemble` stacks several of them."""

    hidden: Sequence[int]
    layernorm: bool = False  # Dense -> LayerNorm -> ReLU, as RLPD's critics
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs, action):
        x = hidden_layers(jnp.concatenate([obs, action], axis=-1), self.hidden, nn.relu, self.matmul_dtype,
                          self.layernorm)
        return dense(1, self.matmul_dtype)(x)[..., 0]


class CriticEnsemble(nn.Module):
    """`size` independent critics computed as one batched call: output shape (size, batch)."""

    hidden: Sequence[int]
    size: int = 2
    layernorm: bool = False
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs, action):
        members = nn.vmap(Critic, variable_axes={"params": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=0, axis_size=self.size)
        return members(self.hidden, self.layernorm, self.matmul_dtype)(obs, action)


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # RLPD's (and SAC's usual) bounds on the Gaussian's log std


class GaussianActor(nn.Module):
    """SAC's policy head: a ReLU MLP giving the mean and log std of a Gaussian that tanh squashes."""

    hidden: Sequence[int]
    action_size: int
    matmul_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs):
        x = hidden_layers(obs, self.hidden, nn.relu, self.matmul_dtype)
        mean = dense(self.action_size, self.matmul_dtype, name="mean")(x)
        log_std = jnp.clip(dense(self.action_size, self.matmul_dtype, name="log_std")(x), LOG_STD_MIN, LOG_STD_MAX)
        return mean, log_std


def tanh_gaussian_sample(mean, log_std, key):
    """a = tanh(mean + std * eps) and its log density, with the change-of-variables correction
    log|det da/du| = sum log(1 - tanh(u)^2), written stably as 2 (log 2 - u - softplus(-2u))."""
    std = jnp.exp(log_std)
    pre_tanh = mean + std * jax.random.normal(key, mean.shape)
    gaussian_log_prob = -0.5 * ((pre_tanh - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2.0 * jnp.pi)
    log_det = 2.0 * (jnp.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.tanh(pre_tanh), jnp.sum(gaussian_log_prob - log_det, axis=-1)


def init_actor(key, hidden, obs_size, action_size, learner: str = "td3"):
    module = GaussianActor(tuple(hidden), action_size) if learner == "sac" else Actor(tuple(hidden), action_size)
    return module.init(key, jnp.zeros((1, obs_size)))["params"]


def init_critic(key, hidden, obs_size, action_size, size: int = 2, layernorm: bool = False):
    module = CriticEnsemble(tuple(hidden), size, layernorm)
    return module.init(key, jnp.zeros((1, obs_size)), jnp.zeros((1, action_size)))["params"]


def actor_apply(hidden, action_size, learner: str = "td3", matmul_dtype: str = "float32"):
    """The deterministic policy: the tanh MLP itself, or for SAC the squashed mean (its mode)."""
    if learner == "sac":
        distribution = gaussian_apply(hidden, action_size, matmul_dtype)
        return lambda params, obs: jnp.tanh(distribution(params, obs)[0])
    module = Actor(tuple(hidden), action_size, matmul_dtype)
    return lambda params, obs: module.apply({"params": params}, obs)


def gaussian_apply(hidden, action_size, matmul_dtype: str = "float32"):
    module = GaussianActor(tuple(hidden), action_size, matmul_dtype)
    return lambda params, obs: module.apply({"params": params}, obs)


def critic_apply(hidden, size: int = 2, layernorm: bool = False, matmul_dtype: str = "float32"):
    module = CriticEnsemble(tuple(hidden), size, layernorm, matmul_dtype)
    return lambda params, obs, action: module.apply({"params": params}, obs, action)
