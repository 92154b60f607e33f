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

from learn.crl.config import LossConfig
from learn.crl.networks import (
    CRLParams,
    Nets,
    action_features,
    energy,
    every_discrete_action,
    goal_features,
    head,
    pairwise_energy,
    state_features,
    tanh_gaussian_sample,
)


def positives(logits: jax.Array) -> jax.Array:
    """The diagonal of ``logits: f32[B, B]``, ``f32[B]``, as a masked row sum rather than ``jnp.diagonal``.

    Under a row-sharded mesh ``jnp.diagonal`` is a gather whose gradient XLA places in a ``conditional`` holding an
    all-gather, beside another all-gather it does not depend on; XLA:CPU may run the two in different orders on
    two devices, and each device then waits at a different collective for ever (seen on a loaded 2-core
    machine). The masked sum is local to each row: exact (one term plus zeros), no collective, no branch.
    """
    eye = jnp.eye(logits.shape[0], dtype=bool)  # bool[B, B]
    return jnp.sum(jnp.where(eye, logits, 0.0), axis=1)


def infonce(logits: jax.Array, contrastive: str, exclude: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """InfoNCE of ``logits: f32[B, B]`` (row: ``(s, a)``, column: goal; the positives on the diagonal) and the
    log-normaliser the logsumexp penalty squares, ``f32[B]``.

    ``contrastive``: ``fwd`` (softmax over goals per row), ``bwd`` (over rows per goal) or ``sym`` (their mean).
    ``exclude: bool[B, B]`` (off-diagonal): pairs left out of every denominator (negatives that are positives,
    such as a row whose reached state satisfies another row's abstract goal); ``None``: none.
    """
    diag = positives(logits)  # f32[B]
    if exclude is not None:
        logits = jnp.where(exclude & ~jnp.eye(logits.shape[0], dtype=bool), -jnp.inf, logits)
    lse = jax.nn.logsumexp(logits, axis=1)  # f32[B]: over goals, per (s, a)
    lse_bwd = jax.nn.logsumexp(logits, axis=0)  # f32[B]: over (s, a), per goal
    if contrastive == "fwd":
        return -jnp.mean(diag - lse), lse
    if contrastive == "bwd":
        return -jnp.mean(diag - lse_bwd), lse_bwd
    return -0.5 * (jnp.mean(diag - lse) + jnp.mean(diag - lse_bwd)), lse


def critic_loss(nets: Nets, critic, params: CRLParams, obs, action, goal, loss: LossConfig,
                exclude: jax.Array | None = None, obs_latent: jax.Array | None = None,
                critic_head: int = 0):  # fmt: skip
    """InfoNCE over the batch (row ``i``'s positive is goal ``i``; :func:`infonce`) plus ``penalty * lse^2``.

    ``critic = (encoder, sa, goal)`` parameters (differentiated; the shared features train through this loss
    only); ``params`` gives the rest (goal statistics). ``obs: f32[B, *obs]``, ``action: int32[B] | f32[B, A]``
    (the stored action), ``goal: f32[B, *goal]``; ``exclude: bool[B, B]``: in-batch pairs that are not negatives
    (``learn.crl.abstract.satisfied_negatives``), left out of the denominators, the accuracy and ``logits_neg``;
    ``obs_latent: f32[B, G]``: the goal space's latent of ``obs`` (networks with ``state_latent``);
    ``critic_head``: the embedding of ``phi`` and ``psi`` compared (1: abstract goals' with ``abstract_head``).
    Returns the scalar loss and metrics.
    """
    encoder, sa, goal_net = critic
    feat = state_features(nets, params, encoder, obs, obs_latent)  # f32[B, F (+ G)]
    phi = head(nets, nets.sa.apply(sa, feat, action_features(nets.actions, action)), critic_head)  # f32[B, K]
    psi = head(nets, nets.goal.apply(goal_net, goal_features(nets, params, goal, encoder)), critic_head)  # [B, K]
    logits = pairwise_energy(phi, psi, nets.energy)  # f32[B, B]
    value, lse = infonce(logits, loss.contrastive, exclude)
    penalty = loss.logsumexp_penalty * jnp.mean(lse**2)
    b = logits.shape[0]
    eye = jnp.eye(b, dtype=bool)
    negative = ~eye if exclude is None else ~eye & ~exclude  # bool[B, B]
    ranked = jnp.where(negative | eye, logits, -jnp.inf)  # f32[B, B]: excluded pairs cannot beat the positive
    metrics = {
        "critic_infonce": value,
        "critic_accuracy": jnp.mean(jnp.argmax(ranked, axis=1) == jnp.arange(b)),
        "logits_pos": jnp.mean(positives(logits)),
        "logits_neg": jnp.sum(jnp.where(negative, logits, 0.0)) / jnp.maximum(jnp.sum(negative), 1),
    }
    if exclude is not None:
        metrics["excluded_negatives"] = jnp.sum(exclude & ~eye) / jnp.maximum(b * (b - 1), 1)
    return value + penalty, metrics


def kl_to_uniform(logits: jax.Array) -> jax.Array:
    """``f32[...]``: KL(softmax(logits) || uniform) in nats, for ``logits: f32[..., n]``."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return jnp.sum(jnp.exp(logp) * logp, axis=-1) + jnp.log(logits.shape[-1])


def q_all_actions(nets: Nets, params: CRLParams, feat: jax.Array, goal_feat: jax.Array,
                  critic_head: int = 0) -> jax.Array:  # fmt: skip
    """``f32[B, n]`` critic logits ``Q(s, a, g)`` of every discrete action, from observation features
    ``f32[B, F]`` and goal features ``f32[B, G]`` (so the CNN, and phi's first-layer product over the features, run
    once per observation, not once per action: :func:`learn.crl.networks.every_discrete_action`),
    by the critic's embedding ``critic_head``."""
    phi = head(nets, every_discrete_action(nets.sa, params.sa, feat, nets.actions.n), critic_head)  # f32[B, n, K]
    psi = head(nets, nets.goal.apply(params.goal, goal_feat), critic_head)  # f32[B, K]
    return energy(phi, psi[:, None, :], nets.energy)


def actor_loss(nets: Nets, actor_params, params: CRLParams, obs, goal, key, loss: LossConfig,
               obs_latent: jax.Array | None = None, critic_head: int = 0):  # fmt: skip
    """Actor objective for ``obs: f32[B, *obs]``, ``goal: f32[B, *goal]`` (``obs_latent: f32[B, G]``: the goal
    space's latent of ``obs``, for networks with ``state_latent``) against the critic's embedding
    ``critic_head``; the critic and the shared features in ``params`` are held fixed.

    Returns the scalar loss and metrics (including ``log_prob: f32[B]`` of sampled actions for the temperature).
    """
    critic = jax.lax.stop_gradient(params)
    feat = state_features(nets, critic, critic.encoder, obs, obs_latent)  # f32[B, F (+ G)]
    goal_feat = goal_features(nets, critic, goal)  # f32[B, G]
    if nets.actions.discrete:
        logits = nets.actor.apply(actor_params, feat, goal_feat)  # f32[B, n]
        probs = jax.nn.softmax(logits, axis=-1)
        q = q_all_actions(nets, critic, feat, goal_feat, critic_head)  # f32[B, n]
        kl = kl_to_uniform(logits)  # f32[B]
        value = jnp.sum(probs * q, axis=-1)  # f32[B]
        total = -jnp.mean(value) + loss.kl_coef * jnp.mean(jnp.maximum(kl, loss.free_bits))
        entropy = jnp.log(nets.actions.n) - kl
        return total, {"actor_q": jnp.mean(value), "kl_uniform": jnp.mean(kl), "entropy": jnp.mean(entropy),
                       "log_prob": -entropy}
    mean, log_std = nets.actor.apply(actor_params, feat, goal_feat)  # f32[B, A] each
    action, logp = tanh_gaussian_sample(key, mean, log_std)  # f32[B, A], f32[B]
    phi = head(nets, nets.sa.apply(critic.sa, feat, action), critic_head)
    psi = head(nets, nets.goal.apply(critic.goal, goal_feat), critic_head)
    q = energy(phi, psi, nets.energy)  # f32[B]
    alpha = jnp.exp(critic.log_alpha)
    total = jnp.mean(alpha * logp - q)
    return total, {"actor_q": jnp.mean(q), "entropy": -jnp.mean(logp), "log_prob": logp}


def alpha_loss(log_alpha: jax.Array, log_prob: jax.Array, loss: LossConfig) -> jax.Array:
    """SAC temperature loss: ``alpha`` grows while the entropy ``-log_prob`` is below ``target_entropy``."""
    return -jnp.mean(jnp.exp(log_alpha) * jax.lax.stop_gradient(log_prob + loss.target_entropy))
