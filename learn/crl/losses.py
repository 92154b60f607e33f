"""CRL objectives: InfoNCE critic with a logsumexp penalty, goal-conditioned actor, SAC temperature.

All are pure functions of parameters and a batch, so tests can take gradients on crafted batches.
Discrete actor: ``-E_pi[Q(s, a, g)] + kl_coef * max(KL(pi || uniform), free_bits)`` with ``Q`` the critic
logit, computed exactly over all actions (the free-bits trick: the KL is only minimised above ``free_bits``).
Continuous actor: ``alpha * log pi(a|s, g) - Q(s, a, g)`` with ``a`` a reparameterised tanh-Gaussian sample,
and the temperature loss ``-log_alpha * (log pi + target_entropy)`` (SAC; target entropy 0 in the paper).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.core import BoxActions, DiscreteActions
from learn.crl.config import LossConfig, NetworkConfig
from learn.crl.networks import (
    Actor,
    GoalEncoder,
    ObsFeatures,
    StateActionEncoder,
    action_features,
    energy,
    pairwise_energy,
    scale_action,
    tanh_gaussian_sample,
)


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


def make_nets(network: NetworkConfig, actions, obs_rank: int = 1, obs_goals: bool = True) -> Nets:
    """The shared features, critic encoders and actor for ``actions`` (discrete or box); ``obs_goals``: goals are
    observations (``goals="observational"``), else a goal space's latents."""
    discrete = isinstance(actions, DiscreteActions)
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
    )


def features(nets: Nets, encoder_params, obs: jax.Array) -> jax.Array:
    """Shared observation features ``f32[N, F]`` of ``obs: f32[N, *obs]``."""
    return nets.encoder.apply(encoder_params, obs)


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
    feat = nets.encoder.apply(encoder, obs)
    stats = None
    if not nets.obs_goals:
        stats = GoalStats(mean=jnp.zeros(goal.shape[-1:]), sq=jnp.ones(goal.shape[-1:]), count=jnp.zeros(()))
        stats = stats.update(goal, 1.0)
    params = CRLParams(encoder=encoder, sa={}, goal={}, actor={}, log_alpha=jnp.zeros(()), goal_stats=stats)
    g = goal_features(nets, params, goal)
    if isinstance(nets.actions, DiscreteActions):
        action = action_features(nets.actions, jnp.zeros(obs.shape[:1], jnp.int32))
    else:
        action = jnp.zeros(obs.shape[:1] + (nets.actions.dim,), jnp.float32)
    return params.replace(
        sa=nets.sa.init(k_sa, feat, action),
        goal=nets.goal.init(k_g, g),
        actor=nets.actor.init(k_pi, feat, g),
        log_alpha=jnp.asarray(loss.init_log_alpha, jnp.float32),
    )


def critic_loss(nets: Nets, critic, params: CRLParams, obs, action, goal, loss: LossConfig):
    """Forward InfoNCE over the batch (row ``i``'s positive is goal ``i``) plus ``penalty * lse^2``.

    ``critic = (encoder, sa, goal)`` parameters (differentiated; the shared features train through this loss
    only); ``params`` gives the rest (goal statistics). ``obs: f32[B, *obs]``, ``action: int32[B] | f32[B, A]``
    (the stored action), ``goal: f32[B, *goal]``. Returns the scalar loss and metrics.
    """
    encoder, sa, goal_net = critic
    phi = nets.sa.apply(sa, features(nets, encoder, obs), action_features(nets.actions, action))  # f32[B, K]
    psi = nets.goal.apply(goal_net, goal_features(nets, params, goal, encoder))  # f32[B, K]
    logits = pairwise_energy(phi, psi, nets.energy)  # f32[B, B]
    diag = jnp.diagonal(logits)  # f32[B]
    lse = jax.nn.logsumexp(logits, axis=1)  # f32[B]: over goals, per (s, a)
    lse_bwd = jax.nn.logsumexp(logits, axis=0)  # f32[B]: over (s, a), per goal
    if loss.contrastive == "fwd":
        infonce = -jnp.mean(diag - lse)
    elif loss.contrastive == "bwd":
        infonce, lse = -jnp.mean(diag - lse_bwd), lse_bwd
    else:
        infonce = -0.5 * (jnp.mean(diag - lse) + jnp.mean(diag - lse_bwd))
    penalty = loss.logsumexp_penalty * jnp.mean(lse**2)
    eye = jnp.eye(logits.shape[0], dtype=bool)
    metrics = {
        "critic_infonce": infonce,
        "critic_accuracy": jnp.mean(jnp.argmax(logits, axis=1) == jnp.arange(logits.shape[0])),
        "logits_pos": jnp.mean(diag),
        "logits_neg": jnp.sum(jnp.where(eye, 0.0, logits)) / jnp.maximum(logits.size - logits.shape[0], 1),
    }
    return infonce + penalty, metrics


def kl_to_uniform(logits: jax.Array) -> jax.Array:
    """``f32[...]``: KL(softmax(logits) || uniform) in nats, for ``logits: f32[..., n]``."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return jnp.sum(jnp.exp(logp) * logp, axis=-1) + jnp.log(logits.shape[-1])


def q_all_actions(nets: Nets, params: CRLParams, feat: jax.Array, goal_feat: jax.Array) -> jax.Array:
    """``f32[B, n]`` critic logits ``Q(s, a, g)`` of every discrete action, from observation features
    ``f32[B, F]`` and goal features ``f32[B, G]`` (so the CNN runs once per observation, not once per action)."""
    n = nets.actions.n
    onehots = jnp.eye(n, dtype=jnp.float32)  # f32[n, n]
    feat_n = jnp.broadcast_to(feat[:, None], (feat.shape[0], n, feat.shape[-1]))  # f32[B, n, F]
    acts = jnp.broadcast_to(onehots[None], (feat.shape[0], n, n))  # f32[B, n, n]
    phi = nets.sa.apply(params.sa, feat_n, acts)  # f32[B, n, K]
    psi = nets.goal.apply(params.goal, goal_feat)  # f32[B, K]
    return energy(phi, psi[:, None, :], nets.energy)


def actor_loss(nets: Nets, actor_params, params: CRLParams, obs, goal, key, loss: LossConfig):
    """Actor objective for ``obs: f32[B, *obs]``, ``goal: f32[B, *goal]``; the critic and the shared features in
    ``params`` are held fixed.

    Returns the scalar loss and metrics (including ``log_prob: f32[B]`` of sampled actions for the temperature).
    """
    critic = jax.lax.stop_gradient(params)
    feat = features(nets, critic.encoder, obs)  # f32[B, F]
    goal_feat = goal_features(nets, critic, goal)  # f32[B, G]
    if isinstance(nets.actions, DiscreteActions):
        logits = nets.actor.apply(actor_params, feat, goal_feat)  # f32[B, n]
        probs = jax.nn.softmax(logits, axis=-1)
        q = q_all_actions(nets, critic, feat, goal_feat)  # f32[B, n]
        kl = kl_to_uniform(logits)  # f32[B]
        value = jnp.sum(probs * q, axis=-1)  # f32[B]
        total = -jnp.mean(value) + loss.kl_coef * jnp.mean(jnp.maximum(kl, loss.free_bits))
        entropy = jnp.log(nets.actions.n) - kl
        return total, {"actor_q": jnp.mean(value), "kl_uniform": jnp.mean(kl), "entropy": jnp.mean(entropy),
                       "log_prob": -entropy}
    mean, log_std = nets.actor.apply(actor_params, feat, goal_feat)  # f32[B, A] each
    action, logp = tanh_gaussian_sample(key, mean, log_std)  # f32[B, A], f32[B]
    phi = nets.sa.apply(critic.sa, feat, action)
    psi = nets.goal.apply(critic.goal, goal_feat)
    q = energy(phi, psi, nets.energy)  # f32[B]
    alpha = jnp.exp(critic.log_alpha)
    total = jnp.mean(alpha * logp - q)
    return total, {"actor_q": jnp.mean(q), "entropy": -jnp.mean(logp), "log_prob": logp}


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, loss: LossConfig) -> jax.Array:
    """SAC temperature loss: ``alpha`` grows while the entropy ``-log_prob`` is below ``target_entropy``."""
    return -jnp.mean(jnp.exp(log_alpha) * jax.lax.stop_gradient(log_prob + loss.target_entropy))


def actor_outputs(nets: Nets, params: CRLParams, obs: jax.Array, goal: jax.Array):
    """The actor's logits (discrete) or ``(mean, log_std)`` for ``obs: f32[B, *obs]``, ``goal: f32[B, *goal]``."""
    return nets.actor.apply(params.actor, features(nets, params.encoder, obs), goal_features(nets, params, goal))


def policy_action(nets: Nets, params: CRLParams, obs, goal, key, deterministic: bool):
    """Actions for ``obs: f32[B, *obs]``, ``goal: f32[B, *goal]``: env actions and what ``phi`` / the buffer stores.

    Discrete: ``int32[B]`` (both). Continuous: env action scaled to the box, and the squashed one in (-1, 1).
    """
    if isinstance(nets.actions, DiscreteActions):
        logits = actor_outputs(nets, params, obs, goal)
        act = jnp.argmax(logits, -1) if deterministic else jax.random.categorical(key, logits, axis=-1)
        act = act.astype(jnp.int32)
        return act, act
    mean, log_std = actor_outputs(nets, params, obs, goal)
    squashed = jnp.tanh(mean) if deterministic else tanh_gaussian_sample(key, mean, log_std)[0]
    return scale_action(nets.actions, squashed), squashed
