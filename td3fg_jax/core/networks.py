"""Networks: the paper's tanh MLP actor and generator, an ensemble of ReLU critics fused on a leading
axis (2 = TD3's twins; RLPD uses 10, with LayerNorm), and SAC's tanh-Gaussian actor.

A `Body` says how the actor's and critics' hidden layers are built: plain (the paper's, the
default), with LayerNorm (RLPD), with Batch Renormalization (CrossQ, whose running statistics are a
second variable collection, "batch_stats", kept in the TrainState beside the parameters), or as
SimBa's residual blocks with LayerNorm."""
import dataclasses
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


@dataclasses.dataclass(frozen=True)
class Body:
    """How a network's hidden layers are built. The defaults are the paper's plain MLP; each switch
    adds layers, so a network without them has exactly today's parameters (Dense_0, Dense_1, ...)."""

    layernorm: bool = False  # Dense -> LayerNorm -> activation (RLPD's critics)
    batchrenorm: bool = False  # CrossQ: BatchRenorm on the input and after every hidden Dense
    residual: bool = False  # SimBa: an embedding Dense, then x + MLP(LayerNorm(x)) blocks, a final LayerNorm
    renorm_momentum: float = 0.99  # running statistics: m <- momentum m + (1 - momentum) batch
    renorm_warmup: int = 100_000  # training calls of plain batch normalisation before r and d are used


class BatchRenorm(nn.Module):
    """Batch Renormalization (Ioffe, 2017), as CrossQ uses it. In training, x is normalised by its
    batch's statistics, corrected toward the running ones by r = std_B / std_run (clipped to
    [1/r_max, r_max]) and d = (mean_B - mean_run) / std_run (clipped to [-d_max, d_max]), both without
    gradient; for the first `warmup` training calls r = 1 and d = 0 (plain batch normalisation) while
    the running statistics settle. In inference (train=False) the running statistics alone are used,
    and nothing is updated. Running mean, variance and the call count live in "batch_stats"."""

    train: bool
    momentum: float = 0.99
    warmup: int = 100_000
    epsilon: float = 1e-3
    r_max: float = 3.0
    d_max: float = 5.0

    @nn.compact
    def __call__(self, x):
        features = x.shape[-1]
        running_mean = self.variable("batch_stats", "mean", lambda: jnp.zeros((features,), jnp.float32))
        running_var = self.variable("batch_stats", "var", lambda: jnp.ones((features,), jnp.float32))
        calls = self.variable("batch_stats", "calls", lambda: jnp.zeros((), jnp.int32))
        scale = self.param("scale", nn.initializers.ones, (features,))
        bias = self.param("bias", nn.initializers.zeros, (features,))
        running_std = jnp.sqrt(running_var.value + self.epsilon)
        if not self.train or self.is_initializing():
            return (x - running_mean.value) / running_std * scale + bias
        axes = tuple(range(x.ndim - 1))
        batch_mean = jnp.mean(x, axes)
        batch_var = jnp.mean(jnp.square(x - batch_mean), axes)
        batch_std = jnp.sqrt(batch_var + self.epsilon)
        renorm = calls.value >= self.warmup
        r = jnp.clip(jax.lax.stop_gradient(batch_std / running_std), 1.0 / self.r_max, self.r_max)
        d = jnp.clip(jax.lax.stop_gradient((batch_mean - running_mean.value) / running_std), -self.d_max, self.d_max)
        r, d = jnp.where(renorm, r, 1.0), jnp.where(renorm, d, 0.0)
        running_mean.value = self.momentum * running_mean.value + (1.0 - self.momentum) * jax.lax.stop_gradient(batch_mean)
        running_var.value = self.momentum * running_var.value + (1.0 - self.momentum) * jax.lax.stop_gradient(batch_var)
        calls.value = calls.value + 1
        return ((x - batch_mean) / batch_std * r + d) * scale + bias


def hidden_layers(x, hidden: Sequence[int], activation, matmul_dtype: str, body: Body | None = None,
                  train: bool = False):
    """The trunk every network shares: Dense (-> LayerNorm | BatchRenorm) -> activation per hidden
    width, or SimBa's residual blocks. Called inside a module's compact method, so its layers are
    that module's (Dense_0, ...). `train` only matters to BatchRenorm (batch statistics, updated)."""
    body = body or Body()
    if body.residual:
        return residual_trunk(x, hidden, matmul_dtype)
    renorm = lambda x: BatchRenorm(train, body.renorm_momentum, body.renorm_warmup)(x)
    if body.batchrenorm:  # CrossQ normalises the raw input too
        x = renorm(x)
    for width in hidden:
        x = dense(width, matmul_dtype)(x)
        if body.layernorm:
            x = nn.LayerNorm()(x)
        if body.batchrenorm:
            x = renorm(x)
        x = activation(x)
    return x


def residual_trunk(x, hidden: Sequence[int], matmul_dtype: str):
    """SimBa (Lee et al., 2024): a Dense embedding to width hidden[0], then one pre-LayerNorm residual
    block x <- x + Dense_w(ReLU(Dense_4w(LayerNorm(x)))) per entry of `hidden` (all widths equal,
    Config.validate checks), then LayerNorm. The identity path keeps the network close to linear early on (SimBa's simplicity bias)."""
    x = dense(hidden[0], matmul_dtype)(x)
    for width in hidden:
        block = nn.LayerNorm()(x)
        block = nn.relu(dense(4 * width, matmul_dtype)(block))
        x = x + dense(width, matmul_dtype)(block)
    return nn.LayerNorm()(x)


class Actor(nn.Module):
    """Deterministic policy in [-1, 1]^A; also used for the BC generator."""

    hidden: Sequence[int]
    action_size: int
    matmul_dtype: str = "float32"
    body: Body = Body()
    train: bool = False

    @nn.compact
    def __call__(self, obs):
        x = hidden_layers(obs, self.hidden, nn.tanh, self.matmul_dtype, body=self.body, train=self.train)
        return nn.tanh(dense(self.action_size, self.matmul_dtype)(x))


class Critic(nn.Module):
    """Q(s, a) for one critic; `CriticEnsemble` stacks several of them."""

    hidden: Sequence[int]
    body: Body = Body()
    matmul_dtype: str = "float32"
    train: bool = False

    @nn.compact
    def __call__(self, obs, action):
        x = hidden_layers(jnp.concatenate([obs, action], axis=-1), self.hidden, nn.relu, self.matmul_dtype,
                          body=self.body, train=self.train)
        return dense(1, self.matmul_dtype)(x)[..., 0]


class CriticEnsemble(nn.Module):
    """`size` independent critics computed as one batched call: output shape (size, batch)."""

    hidden: Sequence[int]
    size: int = 2
    body: Body = Body()
    matmul_dtype: str = "float32"
    train: bool = False

    @nn.compact
    def __call__(self, obs, action):
        # each member has its own parameters and, with BatchRenorm, its own running statistics
        members = nn.vmap(Critic, variable_axes={"params": 0, "batch_stats": 0}, split_rngs={"params": True},
                          in_axes=None, out_axes=0, axis_size=self.size)
        return members(self.hidden, self.body, self.matmul_dtype, self.train)(obs, action)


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


def actor_variables(key, hidden, obs_size, action_size, learner: str = "td3", body: Body = Body()) -> dict:
    """The actor's initial variables: {"params": ...}, and "batch_stats" with BatchRenorm."""
    module = GaussianActor(tuple(hidden), action_size) if learner == "sac" else Actor(tuple(hidden), action_size,
                                                                                      body=body)
    return dict(module.init(key, jnp.zeros((1, obs_size))))


def critic_variables(key, hidden, obs_size, action_size, size: int = 2, body: Body = Body()) -> dict:
    module = CriticEnsemble(tuple(hidden), size, body)
    return dict(module.init(key, jnp.zeros((1, obs_size)), jnp.zeros((1, action_size))))


def init_actor(key, hidden, obs_size, action_size, learner: str = "td3", body: Body = Body()):
    return actor_variables(key, hidden, obs_size, action_size, learner, body)["params"]


def init_critic(key, hidden, obs_size, action_size, size: int = 2, body: Body | None = None):
    return critic_variables(key, hidden, obs_size, action_size, size, body or Body())["params"]


def zero_output_layer(params):
    """An actor's parameters with its last Dense layer's kernel and bias at zero: tanh(0) = 0, so a
    residual actor starts as its base policy (and still learns: the kernel's gradient is not zero)."""
    last = max((name for name in params if name.startswith("Dense_")), key=lambda name: int(name.split("_")[1]))
    return {**params, last: jax.tree.map(jnp.zeros_like, params[last])}


def with_stats(params, stats) -> dict:
    """flax variables from parameters and (BatchRenorm) running statistics; None: no statistics."""
    return {"params": params} if stats is None else {"params": params, "batch_stats": stats}


def actor_apply(hidden, action_size, learner: str = "td3", matmul_dtype: str = "float32", body: Body = Body()):
    """The deterministic policy in inference mode, (params, obs[, stats]) -> action: the tanh MLP
    itself, or for SAC the squashed mean (its mode). `stats`: BatchRenorm's running statistics."""
    if learner == "sac":
        distribution = gaussian_apply(hidden, action_size, matmul_dtype)
        return lambda params, obs, stats=None: jnp.tanh(distribution(params, obs)[0])
    module = Actor(tuple(hidden), action_size, matmul_dtype, body)
    return lambda params, obs, stats=None: module.apply(with_stats(params, stats), obs)


def actor_train_apply(hidden, action_size, matmul_dtype: str = "float32", body: Body = Body()):
    """A BatchRenorm actor in training mode: (params, obs, stats) -> (action, updated stats)."""
    module = Actor(tuple(hidden), action_size, matmul_dtype, body, train=True)

    def apply(params, obs, stats):
        action, updated = module.apply(with_stats(params, stats), obs, mutable=["batch_stats"])
        return action, updated["batch_stats"]

    return apply


def gaussian_apply(hidden, action_size, matmul_dtype: str = "float32"):
    module = GaussianActor(tuple(hidden), action_size, matmul_dtype)
    return lambda params, obs: module.apply({"params": params}, obs)


def critic_apply(hidden, size: int = 2, layernorm: bool = False, matmul_dtype: str = "float32",
                 body: Body | None = None):
    """The ensemble in inference mode: (params, obs, action[, stats]) -> Q, shape (size, batch)."""
    module = CriticEnsemble(tuple(hidden), size, body or Body(layernorm=layernorm), matmul_dtype)
    return lambda params, obs, action, stats=None: module.apply(with_stats(params, stats), obs, action)


def critic_train_apply(hidden, size: int = 2, matmul_dtype: str = "float32", body: Body = Body()):
    """A BatchRenorm ensemble in training mode: (params, obs, action, stats) -> (Q, updated stats)."""
    module = CriticEnsemble(tuple(hidden), size, body, matmul_dtype, train=True)

    def apply(params, obs, action, stats):
        q, updated = module.apply(with_stats(params, stats), obs, action, mutable=["batch_stats"])
        return q, updated["batch_stats"]

    return apply
