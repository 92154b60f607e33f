"""Reward encoding (paper section 2 and A.3): translate ``(reward, goal)`` tuples into one goal ``g*``.

``method="optimise"`` (the paper's): a small generator maps a zero vector (64) through a three-layer MLP (or,
for image goals, through transposed convolutions) to a goal of the space (the space's ``generator_head``: a
straight-through categorical for the paper's space, a non-negative vector for the lattice, a vector in
observation space for observational goals), trained with

    L = E[ -r log E(g_t, g*)  -  (1 - r) log(1 - E(g_t, g*)) ]      (hindsight  +  negative feedback)

where ``E`` is the space's ``reward_log_energy`` (observational goals: ``sigmoid(a cos(g_t, g*) + b)`` with a
learned calibration ``(a, b)``). Negative feedback can be switched off (the paper does so for FetchPush's
observational goals). A generator can be warm-started from the previous one (``init``), as the adaptation to
novel rewards does round after round. ``method="join"``: the space's ``join`` of the rewarding goals (exact for
the lattice; gradient ascent for the paper's space; the normalised mean for observational goals).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from envs.checks import check_bool, check_choice, check_positive, check_positive_int, set_field
from learn.nets import MLP, ImageDecoder


@dataclasses.dataclass(frozen=True)
class RewardEncodingConfig:
    """How a reward is encoded into a goal."""

    method: Literal["optimise", "join"] = "optimise"
    """``optimise``: the paper's generator; ``join``: the space's join of the rewarding goals."""
    negative_feedback: bool = True
    steps: int = 5000
    """Generator updates. The paper makes 1,250 (20,000 observations, an update every 16); at that budget the
    observational baseline stayed well below the best cosine classifier (room AUC 0.58 against 0.72), at 5,000
    steps of 1e-3 it reaches it, so every space gets this budget."""
    batch_size: int = 256
    learning_rate: float = 1e-3
    """Adam's step size (1e-2 left the observational goal noisy: room AUC 0.58 against 0.70)."""
    latent: int = 64
    hidden: int = 256

    def __post_init__(self):
        check_choice("method", self.method, ("optimise", "join"))
        set_field(self, "negative_feedback", check_bool("negative_feedback", self.negative_feedback))
        for what in ("steps", "batch_size", "latent", "hidden"):
            set_field(self, what, check_positive_int(what, getattr(self, what)))
        set_field(self, "learning_rate", check_positive("learning_rate", self.learning_rate))


class GoalGenerator(nn.Module):
    """``zeros(latent) ->`` the raw generator output ``f32[1, out]`` and the calibration scalars ``(a, b)``."""

    out: int
    hidden: int
    image: bool = False

    @nn.compact
    def __call__(self, z):
        if self.image:
            h = MLP((self.hidden, self.hidden), activate_last=True)(z)
            x = ImageDecoder()(h).reshape(z.shape[0], -1)
        else:
            x = MLP((self.hidden, self.hidden, self.out))(z)
        scale = self.param("cos_scale", lambda k: jnp.float32(5.0))
        bias = self.param("cos_bias", lambda k: jnp.float32(0.0))
        return x, scale, bias


def make_generator(space, config: RewardEncodingConfig) -> GoalGenerator:
    """The generator module for ``space``."""
    return GoalGenerator(out=space.goal_dim, hidden=config.hidden, image=space.generator_image)


def init_generator(space, config: RewardEncodingConfig, key: jax.Array):
    """Fresh generator parameters for ``space``."""
    return make_generator(space, config).init(key, jnp.zeros((1, config.latent), jnp.float32))


def encode_reward(space, params, goals: jax.Array, rewards: jax.Array, key: jax.Array,
                  config: RewardEncodingConfig = RewardEncodingConfig(), init=None,
                  valid: jax.Array | None = None) -> tuple[jax.Array, dict]:  # fmt: skip
    """The goal ``f32[G]`` that encodes a reward, from goals ``f32[N, G]`` and their rewards ``f32[N]`` in {0, 1}.

    ``init``: generator parameters to start from (``method="optimise"``; default a fresh init from ``key``).
    ``valid: bool[N]``: which rows hold data (the rest is padding, never drawn), so that growing data can keep one
    shape. Returns the goal and a dict with the final ``loss`` and (``optimise``) the trained ``generator``
    parameters. Jit-able (``space`` and ``config`` are static).
    """
    k_init, k_train = jax.random.split(key)
    valid = jnp.ones(rewards.shape, bool) if valid is None else valid.astype(bool)
    rewards = jnp.where(valid, rewards, 0.0)
    if config.method == "join":
        goal, _ = space.join(params, goals, k_train, mask=rewards > 0.5)
        return goal, {"loss": jnp.float32(0.0)}
    gen = make_generator(space, config)
    z = jnp.zeros((1, config.latent), jnp.float32)
    gen_params = init_generator(space, config, k_init) if init is None else init
    opt = optax.adam(config.learning_rate)
    positives = jnp.maximum(rewards.sum(), 1.0)
    negatives = (1 - rewards) * valid
    # Rewarding goals are drawn as often as the rest, so rare rewards still pull (weights restore the balance).
    p_pos = rewards / positives
    p_neg = negatives / jnp.maximum(negatives.sum(), 1.0)
    half = config.batch_size // 2
    scale = space.generator_scale(goals)
    features = space.reward_goal_features(params, goals)  # f32[N, ...], once for every update

    def loss_fn(gen_params, key):
        k_sample, k_pos, k_neg = jax.random.split(key, 3)
        raw, a, b = gen.apply(gen_params, z)
        g = space.generator_head(raw, k_sample, scale)  # f32[1, G]
        idx_pos = jax.random.choice(k_pos, goals.shape[0], (half,), p=p_pos)
        if config.negative_feedback:
            idx_neg = jax.random.choice(k_neg, goals.shape[0], (config.batch_size - half,), p=p_neg)
            idx = jnp.concatenate([idx_pos, idx_neg])
        else:
            idx = idx_pos
        log_e, log_not_e = space.reward_log_energy(params, features[idx], g, (a, b))
        r = rewards[idx]
        return -jnp.mean(r * log_e + (1.0 - r) * log_not_e)

    def step(carry, key):
        gen_params, state = carry
        loss, grad = jax.value_and_grad(loss_fn)(gen_params, key)
        updates, state = opt.update(grad, state)
        return (optax.apply_updates(gen_params, updates), state), loss

    (gen_params, _), losses = jax.lax.scan(
        step, (gen_params, opt.init(gen_params)), jax.random.split(k_train, config.steps)
    )
    raw, _, _ = gen.apply(gen_params, z)
    return space.generator_head(raw, None, scale)[0], {"loss": losses[-1], "generator": gen_params}
