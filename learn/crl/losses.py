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
    StateActionEncoder,
    action_features,
    energy,
    pairwise_energy,
    tanh_gaussian_sample,
)


@struct.dataclass
class CRLParams:
    """Parameters of the critic's two encoders, the actor and the entropy temperature."""

    sa: dict  # phi(s, a)
    goal: dict  # psi(g)
    actor: dict
    log_alpha: jax.Array  # f32[]


@struct.dataclass
class Nets:
    """The Flax modules (static) and what the losses need to know about actions."""

    sa: StateActionEncoder = struct.field(pytree_node=False)
    goal: GoalEncoder = struct.field(pytree_node=False)
    actor: Actor = struct.field(pytree_node=False)
    actions: DiscreteActions | BoxActions = struct.field(pytree_node=False)
    energy: str = struct.field(pytree_node=False)


def make_nets(network: NetworkConfig, actions, obs_rank: int = 1, goal_rank: int = 1) -> Nets:
    """The critic encoders and actor for ``actions`` (discrete or box)."""
    discrete = isinstance(actions, DiscreteActions)
    num_outputs = actions.n if discrete else actions.dim
    return Nets(
        sa=StateActionEncoder(network, obs_rank),
        goal=GoalEncoder(network, goal_rank),
        actor=Actor(network, num_outputs, discrete, obs_rank, goal_rank),
        actions=actions,
        energy=network.energy,
    )


def init_params(nets: Nets, key: jax.Array, obs: jax.Array, goal: jax.Array, loss: LossConfig) -> CRLParams:
    """Fresh parameters from example ``obs: f32[N, *obs]`` and ``goal: f32[N, *goal]``."""
    k_sa, k_g, k_pi = jax.random.split(key, 3)
    if isinstance(nets.actions, DiscreteActions):
        action = action_features(nets.actions, jnp.zeros(obs.shape[:1], jnp.int32))
    else:
        action = jnp.zeros(obs.shape[:1] + (nets.actions.dim,), jnp.float32)
    return CRLParams(
        sa=nets.sa.init(k_sa, obs, action),
        goal=nets.goal.init(k_g, goal),
        actor=nets.actor.init(k_pi, obs, goal),
        log_alpha=jnp.asarray(loss.init_log_alpha, jnp.float32),
    )


def critic_loss(nets: Nets, sa_params, goal_params, obs, action, goal, loss: LossConfig):
    """Forward InfoNCE over the batch (row ``i``'s positive is goal ``i``) plus ``penalty * lse^2``.

    ``obs: f32[B, *obs]``, ``action: int32[B] | f32[B, A]`` (the stored action), ``goal: f32[B, G]``.
    Returns the scalar loss and metrics.
    """
    phi = nets.sa.apply(sa_params, obs, action_features(nets.actions, action))  # f32[B, K]
    psi = nets.goal.apply(goal_params, goal)  # f32[B, K]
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


def q_all_actions(nets: Nets, params: CRLParams, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """``f32[B, n]`` critic logits ``Q(s, a, g)`` of every discrete action."""
    n = nets.actions.n
    onehots = jnp.eye(n, dtype=jnp.float32)  # f32[n, n]
    obs_n = jnp.broadcast_to(obs[:, None], (obs.shape[0], n) + obs.shape[1:])  # f32[B, n, *obs]
    acts = jnp.broadcast_to(onehots[None], (obs.shape[0], n, n))  # f32[B, n, n]
    phi = nets.sa.apply(params.sa, obs_n, acts)  # f32[B, n, K]
    psi = nets.goal.apply(params.goal, goal)  # f32[B, K]
    return energy(phi, psi[:, None, :], nets.energy)


def actor_loss(nets: Nets, actor_params, params: CRLParams, obs, goal, key, loss: LossConfig):
    """Actor objective for ``obs: f32[B, *obs]``, ``goal: f32[B, G]``; the critic in ``params`` is held fixed.

    Returns the scalar loss and metrics (including ``log_prob: f32[B]`` of sampled actions for the temperature).
    """
    critic = jax.lax.stop_gradient(params)
    if isinstance(nets.actions, DiscreteActions):
        logits = nets.actor.apply(actor_params, obs, goal)  # f32[B, n]
        probs = jax.nn.softmax(logits, axis=-1)
        q = q_all_actions(nets, critic, obs, goal)  # f32[B, n]
        kl = kl_to_uniform(logits)  # f32[B]
        value = jnp.sum(probs * q, axis=-1)  # f32[B]
        total = -jnp.mean(value) + loss.kl_coef * jnp.mean(jnp.maximum(kl, loss.free_bits))
        entropy = jnp.log(nets.actions.n) - kl
        return total, {"actor_q": jnp.mean(value), "kl_uniform": jnp.mean(kl), "entropy": jnp.mean(entropy),
                       "log_prob": -entropy}
    mean, log_std = nets.actor.apply(actor_params, obs, goal)  # f32[B, A] each
    action, logp = tanh_gaussian_sample(key, mean, log_std)  # f32[B, A], f32[B]
    phi = nets.sa.apply(critic.sa, obs, action)
    psi = nets.goal.apply(critic.goal, goal)
    q = energy(phi, psi, nets.energy)  # f32[B]
    alpha = jnp.exp(critic.log_alpha)
    total = jnp.mean(alpha * logp - q)
    return total, {"actor_q": jnp.mean(q), "entropy": -jnp.mean(logp), "log_prob": logp}


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, loss: LossConfig) -> jax.Array:
    """SAC temperature loss: ``alpha`` grows while the entropy ``-log_prob`` is below ``target_entropy``."""
    return -jnp.mean(jnp.exp(log_alpha) * jax.lax.stop_gradient(log_prob + loss.target_entropy))


def policy_action(nets: Nets, actor_params, obs, goal, key, deterministic: bool):
    """Actions for ``obs: f32[B, *obs]``, ``goal: f32[B, G]``: env actions and what ``phi`` / the buffer stores.

    Discrete: ``int32[B]`` (both). Continuous: env action scaled to the box, and the squashed one in (-1, 1).
    """
    if isinstance(nets.actions, DiscreteActions):
        logits = nets.actor.apply(actor_params, obs, goal)
        act = jnp.argmax(logits, -1) if deterministic else jax.random.categorical(key, logits, axis=-1)
        act = act.astype(jnp.int32)
        return act, act
    mean, log_std = nets.actor.apply(actor_params, obs, goal)
    squashed = jnp.tanh(mean) if deterministic else tanh_gaussian_sample(key, mean, log_std)[0]
    box = nets.actions
    return box.low + 0.5 * (squashed + 1.0) * (box.high - box.low), squashed
