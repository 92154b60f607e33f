"""CRL networks: the contrastive critic ``phi(s, a)``, ``psi(g)`` and the goal-conditioned actor (paper A.3).

Vector observations go into the MLPs as they are; image observations (rank 3) first through one Nature CNN
(``learn/nets.py``) whose features all three share (trained by the critic's loss only). Discrete actions enter
``phi`` one-hot; the discrete actor outputs categorical logits, the continuous one the mean and log-std of a
tanh-squashed Gaussian. With latent goals (``state_latent``) ``phi`` and the actor also see the goal space's
latent of their own observation (``state_features``), so that the critic compares a state and a goal in one
space. ``Nets`` holds the (static) modules, ``CRLParams`` their parameters and the running
statistics that standardise latent goals (``GoalStats``); ``init_params`` makes fresh ones.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from envs.core import BoxActions, DiscreteActions
from learn.crl.config import LossConfig, NetworkConfig
from learn.nets import MLP, NatureCNN

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class ObsFeatures(nn.Module):
    """Observation features shared by ``phi``, the actor and (observational image goals) ``psi``: the identity
    for vectors, the Nature CNN for images (``obs_rank`` 3), so that a batch's CNN runs once per observation."""

    obs_rank: int
    image_features: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.obs_rank == 3:
            return NatureCNN(self.image_features)(obs)
        return obs.astype(jnp.float32)


def critic_heads(config: NetworkConfig) -> int:
    """Embeddings ``phi`` and ``psi`` end in: 2 with ``abstract_head`` (concrete, abstract), else 1."""
    return 2 if config.abstract_head else 1


class StateActionEncoder(nn.Module):
    """``phi(s, a)``: observation features ``f32[..., F]``, action (one-hot or vector) ``f32[..., A]`` ->
    ``f32[..., H * K]`` (``H``: :func:`critic_heads`; :func:`head` picks one)."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, features: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([features, action.astype(jnp.float32)], axis=-1)
        widths = tuple(self.config.critic_hidden) + (self.config.repr_dim * critic_heads(self.config),)
        return MLP(widths, layer_norm=self.config.layer_norm)(x)


class GoalEncoder(nn.Module):
    """``psi(g)``: goal features ``f32[..., G]`` (latent goals, or observation features) -> ``f32[..., H * K]``."""

    config: NetworkConfig

    @nn.compact
    def __call__(self, goal: jax.Array) -> jax.Array:
        widths = tuple(self.config.critic_hidden) + (self.config.repr_dim * critic_heads(self.config),)
        return MLP(widths, layer_norm=self.config.layer_norm)(goal)


def every_discrete_action(sa: StateActionEncoder, sa_params, features: jax.Array, n: int) -> jax.Array:
    """``phi`` of ``features: f32[B, F]`` with each of ``n`` discrete actions, ``f32[B, n, H * K]``: what
    ``sa.apply(sa_params, features[:, None], one_hot(arange(n)))`` gives (to float rounding), with the first layer's
    product over the features done once per row instead of once per action (the one-hot part of that product is
    a row of the kernel). Forward only: for the actor's ``Q`` of every action."""
    layers = sa_params["params"]["MLP_0"]  # Dense_0 ... Dense_{L-1} (LayerNorm_0 ... ), ReLU between
    depth = len(sa.config.critic_hidden) + 1
    dense_layers = sum(name.startswith("Dense_") for name in layers)
    if dense_layers != depth:
        raise ValueError(f"phi has {dense_layers} layers, its config {depth}")
    kernel, bias = layers["Dense_0"]["kernel"], layers["Dense_0"]["bias"]  # f32[F + n, W], f32[W]
    f = features.shape[-1]
    if kernel.shape[0] != f + n:
        raise ValueError(f"phi's first layer takes {kernel.shape[0]} inputs, not {f} features + {n} actions")
    x = (features @ kernel[:f] + bias)[:, None, :] + kernel[f:][None]  # f32[B, n, W]
    for i in range(1, depth):
        if sa.config.layer_norm:
            x = nn.LayerNorm().apply({"params": layers[f"LayerNorm_{i - 1}"]}, x)
        dense = layers[f"Dense_{i}"]
        x = jax.nn.relu(x) @ dense["kernel"] + dense["bias"]
    return x


def head(nets: Nets, x: jax.Array, index: int) -> jax.Array:
    """Embedding ``index`` (0: concrete goals, 1: abstract, with ``abstract_head``) ``f32[..., K]`` of ``phi`` or
    ``psi`` output ``x: f32[..., H * K]``."""
    heads = critic_heads(nets.sa.config)
    if not 0 <= index < heads:
        raise ValueError(f"critic head {index} of {heads} (abstract_head: {nets.sa.config.abstract_head})")
    if heads == 1:
        return x
    k = nets.sa.config.repr_dim
    return x[..., index * k : (index + 1) * k]


class Actor(nn.Module):
    """``pi(a | s, g)`` of observation and goal features: categorical logits ``f32[..., n]`` or Gaussian
    ``(mean, log_std)`` ``f32[..., A]`` each."""

    config: NetworkConfig
    num_outputs: int
    discrete: bool

    @nn.compact
    def __call__(self, features: jax.Array, goal: jax.Array):
        x = jnp.concatenate([features, goal], axis=-1)
        width = self.num_outputs if self.discrete else 2 * self.num_outputs
        out = MLP(tuple(self.config.actor_hidden) + (width,), layer_norm=self.config.layer_norm)(x)
        if self.discrete:
            return out
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def energy(phi: jax.Array, psi: jax.Array, kind: str) -> jax.Array:
    """Critic logits between ``phi: f32[..., K]`` and ``psi: f32[..., K]`` (broadcast): ``f32[...]``."""
    if kind == "dot":
        return jnp.sum(phi * psi, axis=-1)
    return -jnp.sqrt(jnp.sum((phi - psi) ** 2, axis=-1) + 1e-12)


def pairwise_energy(phi: jax.Array, psi: jax.Array, kind: str) -> jax.Array:
    """All-pairs critic logits ``f32[B, B]`` of ``phi: f32[B, K]`` and ``psi: f32[B, K]`` (row: phi)."""
    if kind == "dot":
        return phi @ psi.T
    sq = jnp.sum(phi**2, -1)[:, None] + jnp.sum(psi**2, -1)[None, :] - 2.0 * phi @ psi.T  # f32[B, B]
    return -jnp.sqrt(jnp.maximum(sq, 0.0) + 1e-12)


def action_features(actions: DiscreteActions | BoxActions, action: jax.Array) -> jax.Array:
    """What ``phi`` sees of an action: one-hot ``f32[..., n]`` for discrete ``int32[...]``, else the vector."""
    if actions.discrete:
        return jax.nn.one_hot(action, actions.n, dtype=jnp.float32)
    return action.astype(jnp.float32)


def tanh_gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample of ``tanh(N(mean, std))`` in (-1, 1): action ``f32[..., A]``, log-prob ``f32[...]``."""
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape)  # f32[..., A]
    logp = jnp.sum(-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)
    # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)), numerically stable.
    logp = logp - jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    return jnp.tanh(u), logp


def scale_action(actions: BoxActions, squashed: jax.Array) -> jax.Array:
    """Map ``f32[..., A]`` in (-1, 1) to ``[low, high]``."""
    return actions.low + 0.5 * (squashed + 1.0) * (actions.high - actions.low)


def unscale_action(actions: BoxActions, action: jax.Array) -> jax.Array:
    """Inverse of :func:`scale_action`: env actions in ``[low, high]`` to ``[-1, 1]``."""
    return 2.0 * (action - actions.low) / (actions.high - actions.low) - 1.0


@struct.dataclass
class GoalStats:
    """Running per-dimension mean and second moment of latent goals (no gradient; updated from each batch)."""

    mean: jax.Array  # f32[G]
    sq: jax.Array  # f32[G]: mean of g^2
    count: jax.Array  # f32[]: batches seen (the average is exact until 1 / rate of them)

    def normalise(self, goal: jax.Array) -> jax.Array:
        """``f32[..., G]`` standardised per dimension."""
        var = jnp.maximum(self.sq - jnp.square(self.mean), 0.0)
        return (goal - self.mean) * jax.lax.rsqrt(var + 1e-6)

    def update(self, goal: jax.Array, rate: float) -> GoalStats:
        """The statistics after one more batch ``goal: f32[N, G]``: a running mean, then an EMA with ``rate``."""
        goal = jax.lax.stop_gradient(goal)
        w = jnp.maximum(rate, 1.0 / (self.count + 1.0))
        return GoalStats(mean=(1 - w) * self.mean + w * jnp.mean(goal, 0),
                         sq=(1 - w) * self.sq + w * jnp.mean(jnp.square(goal), 0), count=self.count + 1.0)


@struct.dataclass
class CRLParams:
    """Parameters of the shared observation features, the critic's two encoders, the actor, the entropy
    temperature, and the latent-goal statistics."""

    encoder: dict  # observation features (the Nature CNN for images; empty for vectors)
    sa: dict  # phi(s, a)
    goal: dict  # psi(g)
    actor: dict
    log_alpha: jax.Array  # f32[]
    goal_stats: GoalStats | None = None  # latent goals only (``NetworkConfig.latent_goal_norm``)


@struct.dataclass
class Nets:
    """The Flax modules (static) and what the losses need to know about observations, goals and actions."""

    encoder: ObsFeatures = struct.field(pytree_node=False)
    sa: StateActionEncoder = struct.field(pytree_node=False)
    goal: GoalEncoder = struct.field(pytree_node=False)
    actor: Actor = struct.field(pytree_node=False)
    actions: DiscreteActions | BoxActions = struct.field(pytree_node=False)
    energy: str = struct.field(pytree_node=False)
    obs_goals: bool = struct.field(pytree_node=False, default=True)
    """Goals are observations (through the shared features), else latent vectors of a goal space."""
    goal_norm: bool = struct.field(pytree_node=False, default=False)
    """Latent goals are standardised by ``CRLParams.goal_stats`` before ``psi`` and the actor."""
    state_latent: bool = struct.field(pytree_node=False, default=False)
    """``phi`` and the actor see the goal space's latent of the observation beside its features
    (``NetworkConfig.state_latent``; latent goals only)."""


def make_nets(network: NetworkConfig, actions, obs_rank: int = 1, obs_goals: bool = True) -> Nets:
    """The shared features, critic encoders and actor for ``actions`` (discrete or box); ``obs_goals``: goals are
    observations (``goals="observational"``), else a goal space's latents."""
    discrete = actions.discrete
    num_outputs = actions.n if discrete else actions.dim
    return Nets(
        encoder=ObsFeatures(obs_rank, network.image_features),
        sa=StateActionEncoder(network),
        goal=GoalEncoder(network),
        actor=Actor(network, num_outputs, discrete),
        actions=actions,
        energy=network.energy,
        obs_goals=obs_goals,
        goal_norm=network.latent_goal_norm and not obs_goals,
        state_latent=network.state_latent and not obs_goals,
    )


def features(nets: Nets, encoder_params, obs: jax.Array) -> jax.Array:
    """Shared observation features ``f32[N, F]`` of ``obs: f32[N, *obs]``."""
    return nets.encoder.apply(encoder_params, obs)


def state_features(nets: Nets, params: CRLParams, encoder_params, obs: jax.Array,
                   obs_latent: jax.Array | None) -> jax.Array:  # fmt: skip
    """What ``phi`` and the actor see of ``obs: [N, *obs]``: its shared features ``f32[N, F]``, and with
    ``nets.state_latent`` beside them the goal space's latent of ``obs`` (``obs_latent: f32[N, G]``, standardised
    as goals are): ``f32[N, F + G]``."""
    feat = features(nets, encoder_params, obs)
    if not nets.state_latent:
        return feat
    if obs_latent is None:
        raise ValueError("these networks take the goal space's latent of each observation (state_latent): pass "
                         "obs_latent")
    return jnp.concatenate([feat, goal_features(nets, params, obs_latent)], axis=-1)


def goal_features(nets: Nets, params: CRLParams, goal: jax.Array, encoder_params=None) -> jax.Array:
    """What ``psi`` and the actor see of ``goal``: shared features of observation goals (with
    ``encoder_params``, default ``params.encoder``), standardised latent goals, or latent goals as they are."""
    if nets.obs_goals:
        return features(nets, params.encoder if encoder_params is None else encoder_params, goal)
    if nets.goal_norm:
        return params.goal_stats.normalise(goal)
    return goal


def init_params(nets: Nets, key: jax.Array, obs: jax.Array, goal: jax.Array, loss: LossConfig) -> CRLParams:
    """Fresh parameters from example ``obs: f32[N, *obs]`` and ``goal: f32[N, *goal]`` (the latent-goal statistics
    start from ``goal``'s)."""
    k_enc, k_sa, k_g, k_pi = jax.random.split(key, 4)
    encoder = nets.encoder.init(k_enc, obs)
    stats = None
    if not nets.obs_goals:
        stats = GoalStats(mean=jnp.zeros(goal.shape[-1:]), sq=jnp.ones(goal.shape[-1:]), count=jnp.zeros(()))
        stats = stats.update(goal, 1.0)
    params = CRLParams(encoder=encoder, sa={}, goal={}, actor={}, log_alpha=jnp.zeros(()), goal_stats=stats)
    g = goal_features(nets, params, goal)
    feat = state_features(nets, params, encoder, obs, goal)  # an example latent of the right size
    action = action_features(nets.actions, jnp.zeros(obs.shape[:1] + nets.actions.shape, nets.actions.dtype))
    return params.replace(
        sa=nets.sa.init(k_sa, feat, action),
        goal=nets.goal.init(k_g, g),
        actor=nets.actor.init(k_pi, feat, g),
        log_alpha=jnp.asarray(loss.init_log_alpha, jnp.float32),
    )
