"""The paper's goal space: GRU sequence encoder -> 16x16 straight-through categorical latent -> MLP energy.

Paper section 2 and A.3: observations are encoded (MLP or Nature CNN), a GRU (256) reads the sequence, a
discrete-VAE head (two hidden layers) gives 16 categoricals of 16 classes whose one-hot samples (straight-
through gradients) are the goal ``g`` (256 floats). ``E(x, y) = sigmoid(MLP([x, y]))`` says "x is more
concrete than y" and is trained with BCE on subset pairs; during a warm-up (A.4) single observations are also
reconstructed from their goals and the categoricals are pulled towards uniform with a loosening weight.

Join / meet are found by gradient ascent on ``sum_i log E(g_i, g)`` / ``sum_i log E(g, g_i)`` over relaxed
(softmax) goals from several random starts.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from learn.energy.base import bce_from_log, default_ids, pair_metrics
from learn.energy.config import GoalModelConfig
from learn.energy.pairs import PairSampler
from learn.nets import MLP, ImageDecoder, ObsEncoder


class PaperNet(nn.Module):
    """The networks of the paper's goal model; methods are applied with ``method=``."""

    config: GoalModelConfig
    obs_shape: tuple[int, ...]

    def setup(self):
        cfg = self.config
        self.encoder = ObsEncoder(cfg.obs_features, cfg.hidden)
        self.gru = nn.RNN(nn.GRUCell(cfg.gru_size), return_carry=True)
        self.head = MLP((cfg.hidden, cfg.hidden, cfg.num_categoricals * cfg.num_classes))
        self.energy_mlp = MLP((cfg.hidden,) * (cfg.energy_layers - 1) + (1,))
        if len(self.obs_shape) == 3:
            self.decoder = ImageDecoder()
        else:
            self.decoder = MLP((cfg.hidden, cfg.hidden, self.obs_shape[0]))

    def features(self, obs):
        """``f32[..., *obs_shape] -> f32[..., F]``."""
        rank = len(self.obs_shape)
        lead = obs.shape[: obs.ndim - rank]
        h = self.encoder(obs.reshape((-1,) + self.obs_shape), rank)
        return h.reshape(lead + (h.shape[-1],))

    def logits(self, feats, mask):
        """Categorical logits ``f32[N, C, K]`` of sequences of features ``f32[N, T, F]`` (valid steps first)."""
        cfg = self.config
        carry, _ = self.gru(feats, seq_lengths=mask.sum(axis=1).astype(jnp.int32))
        return self.head(carry).reshape(-1, cfg.num_categoricals, cfg.num_classes)

    def energy_logit(self, x, y):
        """``f32[...]``: the energy's pre-sigmoid logit for goals ``x, y: f32[..., G]``."""
        return self.energy_mlp(jnp.concatenate([x, y], axis=-1))[..., 0]

    def decode(self, g):
        return self.decoder(g)

    def __call__(self, obs, mask):  # for init: touches every submodule
        logits = self.logits(self.features(obs), mask)
        g = jax.nn.one_hot(jnp.argmax(logits, -1), logits.shape[-1]).reshape(logits.shape[0], -1)
        return self.energy_logit(g, g), self.decode(g)


def straight_through(key, logits):
    """One-hot samples ``f32[N, C, K]`` of the categoricals with the gradient of their probabilities."""
    probs = jax.nn.softmax(logits, axis=-1)
    sample = jax.nn.one_hot(jax.random.categorical(key, logits), logits.shape[-1])
    return probs + jax.lax.stop_gradient(sample - probs)


def mode(logits):
    """The most likely one-hot code ``f32[N, C, K]``."""
    return jax.nn.one_hot(jnp.argmax(logits, axis=-1), logits.shape[-1])


def kl_to_uniform(logits):
    """Mean over rows of the summed KL(q || uniform) of the categoricals, in nats."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    kl = jnp.sum(jnp.exp(logp) * (logp + jnp.log(logits.shape[-1])), axis=-1)  # f32[N, C]
    return jnp.mean(jnp.sum(kl, axis=-1))


class PaperGoalSpace:
    """Implements :class:`learn.goal_space.GoalSpace` as the paper writes it."""

    def __init__(self, config: GoalModelConfig, obs_shape: tuple[int, ...]):
        self.config = config
        self.obs_shape = tuple(obs_shape)
        self.goal_dim = config.num_categoricals * config.num_classes
        self.net = PaperNet(config, self.obs_shape)
        self.sampler = PairSampler(config.pairs)

    def init(self, key: jax.Array):
        obs = jnp.zeros((1, 2) + self.obs_shape, jnp.float32)
        return self.net.init(key, obs, jnp.ones((1, 2), bool))

    def _logits(self, params, obs, mask):
        feats = self.net.apply(params, obs, method=PaperNet.features)
        return self.net.apply(params, feats, mask, method=PaperNet.logits)

    def encode(self, params, obs, mask):
        logits = self._logits(params, obs, mask)
        return mode(logits).reshape(logits.shape[0], -1)

    def energy(self, params, x, y):
        return jax.nn.sigmoid(self._energy_logits(params, x, y))

    def warmup_weights(self, step):
        """``(reconstruction weight, KL weight)`` at ``step`` env steps."""
        cfg = self.config
        if cfg.warmup_env_steps == 0:
            return jnp.float32(0.0), jnp.float32(0.0)
        frac = jnp.clip(1.0 - step / cfg.warmup_env_steps, 0.0, 1.0)
        return cfg.recon_weight * (step < cfg.warmup_env_steps), cfg.kl_weight * frac

    def loss(self, params, traj_obs, key, step, traj_ids=None):
        cfg = self.config
        k_pairs, k_x, k_y, k_single, k_pick = jax.random.split(key, 5)
        ids = default_ids(traj_obs) if traj_ids is None else traj_ids
        pairs = self.sampler(k_pairs, ids, cfg.batch_size)
        apply = self.net.apply
        feats = apply(params, traj_obs, method=PaperNet.features)  # f32[B, L, F]: each observation once
        flat = feats.reshape(-1, feats.shape[-1])
        logits_x = apply(params, flat[pairs.x_idx], pairs.x_mask, method=PaperNet.logits)  # f32[N, C, K]
        logits_y = apply(params, flat[pairs.y_idx], pairs.y_mask, method=PaperNet.logits)
        n = cfg.batch_size
        gx = straight_through(k_x, logits_x).reshape(n, -1)
        gy = straight_through(k_y, logits_y).reshape(n, -1)
        logit = apply(params, gx, gy, method=PaperNet.energy_logit)  # f32[N]
        bce = bce_from_log(jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit), pairs.label)

        # Warm-up: reconstruct single observations from their goals; pull the categoricals towards uniform.
        pick = jax.random.randint(k_pick, (n,), 0, flat.shape[0])
        single_logits = apply(params, flat[pick][:, None], jnp.ones((n, 1), bool), method=PaperNet.logits)
        g_single = straight_through(k_single, single_logits).reshape(n, -1)
        target = traj_obs.reshape((-1,) + self.obs_shape)[pick]
        if target.dtype == jnp.uint8:
            target = target.astype(jnp.float32) / 255.0
        recon = jnp.mean(jnp.square(apply(params, g_single, method=PaperNet.decode) - target))
        kl = kl_to_uniform(jnp.concatenate([logits_x, logits_y, single_logits]))
        w_recon, w_kl = self.warmup_weights(step)
        total = bce + w_recon * recon + w_kl * kl
        metrics = {"loss_bce": bce, "loss_recon": recon, "kl_uniform": kl, "w_recon": w_recon, "w_kl": w_kl}
        metrics.update(pair_metrics(jax.nn.sigmoid(logit), pairs))
        return total, metrics

    def _ascend(self, params, objective, key, num_starts, steps, lr):
        cfg = self.config
        z0 = jax.random.normal(key, (num_starts, cfg.num_categoricals, cfg.num_classes))
        opt = optax.adam(lr)

        def relaxed(z):
            return jax.nn.softmax(z, axis=-1).reshape(num_starts, -1)

        def step(carry, _):
            z, state = carry
            grad = jax.grad(lambda z: -objective(relaxed(z)).sum())(z)
            updates, state = opt.update(grad, state)
            return (optax.apply_updates(z, updates), state), None

        (z, _), _ = jax.lax.scan(step, (z0, opt.init(z0)), None, length=steps)
        return mode(z).reshape(num_starts, -1)

    def join(self, params, goals, key, others=None, num_starts=8, steps=200, lr=0.1, minimality=1.0):
        """More abstract goals ``f32[S, G]`` above all of ``goals: f32[n, G]`` by gradient ascent on
        ``sum_i log E(g_i, g)``, from ``num_starts`` random starts; with ``others: f32[m, G]`` (goals outside the
        set) a minimality term ``minimality * mean_j log(1 - E(o_j, g))`` keeps the join from going to the top.
        Returns the goals and ``E(g_i, g_s)`` as ``f32[S, n]``."""

        def objective(g):  # f32[S, G] -> f32[S]
            e = self._energy_logits(params, goals[None], g[:, None])  # f32[S, n]
            value = jnp.sum(jax.nn.log_sigmoid(e), axis=1)
            if others is not None:
                o = self._energy_logits(params, others[None], g[:, None])
                value = value + minimality * goals.shape[0] * jnp.mean(jax.nn.log_sigmoid(-o), axis=1)
            return value

        g = self._ascend(params, objective, key, num_starts, steps, lr)
        return g, self.energy(params, goals[None], g[:, None])

    def meet(self, params, goals, key, num_starts=8, steps=200, lr=0.1):
        """More concrete goals below all of ``goals`` (ascent on ``sum_i log E(g, g_i)``), and ``E(g_s, g_i)``."""

        def objective(g):
            return jnp.sum(jax.nn.log_sigmoid(self._energy_logits(params, g[:, None], goals[None])), axis=1)

        g = self._ascend(params, objective, key, num_starts, steps, lr)
        return g, self.energy(params, g[:, None], goals[None])

    def _energy_logits(self, params, x, y):
        x, y = jnp.broadcast_arrays(x, y)
        return self.net.apply(params, x, y, method=PaperNet.energy_logit)
