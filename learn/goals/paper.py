"""The paper's goal space: GRU sequence encoder -> 16x16 straight-through categorical latent -> MLP energy.

Paper section 2 and A.3: observations are encoded (MLP or Nature CNN), a GRU (256) reads the sequence, a
discrete-VAE head (two hidden layers) gives 16 categoricals of 16 classes whose one-hot samples (straight-
through gradients) are the goal ``g`` (256 floats). ``E(x, y) = sigmoid(MLP([x, y]))`` says "x is more
concrete than y" and is trained with BCE on subset pairs. During a warm-up (A.4, 50,000 env steps) single
observations are also reconstructed from their goals (a unit-variance Gaussian log-likelihood summed over the
observation's dimensions, as in the discrete VAE the paper builds on), and a KL constraint to the uniform
distribution holds the categoricals, loosening as free bits: each categorical's KL costs nothing below a bound
that grows from 0 to ``ln K`` (``kl_free_nats``) over the warm-up, so that the constraint is gone once it ends. A
1 % uniform mix in every categorical keeps the straight-through gradient alive on saturated ones. ``PaperConfig``
names each of these and the departures (``recon_after_warmup``, ``usage_weight``); ``docs/results/paper_space.md``
measures them.

Join / meet are found by gradient ascent on ``sum_i log E(g_i, g)`` / ``sum_i log E(g, g_i)`` over relaxed
(softmax) goals from several random starts (the best start is kept).

The ``paper_usage`` variant (``PaperUsageConfig``) adds, for the whole run, a penalty on low entropy of the
batch-averaged code usage of each categorical: the smallest change that keeps the latent from collapsing onto a
few codes.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from learn.goals.base import GoalSpace, bce_from_log, masked_or_all, pair_metrics
from learn.goals.config import PaperConfig
from learn.goals.pairs import PairSampler
from learn.nets import MLP, ImageDecoder, ObsEncoder

GRU_BLOCKS = 2
"""Blocks of rows in the training loss's GRU recurrence (``PaperNet.logits_of_gates``). On GridWorld's batches of
256 pairs, 8, 4, 2 and 1 blocks gave gradients of 304, 262, 249 and 270 ms."""


class PaperNet(nn.Module):
    """The networks of the paper's goal model; methods are applied with ``method=``."""

    config: PaperConfig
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

    def gate_inputs(self, feats):
        """``f32[..., F] -> f32[..., 3H]``: the GRU's input projections (reset, update, candidate gates, biases
        included) of each observation's features. They depend on one observation alone, so a batch computes them
        once per observation and gathers them into its sequences."""
        cell = self._gru_params()
        kernel = jnp.concatenate([cell[g]["kernel"] for g in ("ir", "iz", "in")], axis=1)  # f32[F, 3H]
        bias = jnp.concatenate([cell[g]["bias"] for g in ("ir", "iz", "in")])  # f32[3H]
        return feats @ kernel + bias

    def logits_of_gates(self, gates, idx, mask):
        """Categorical logits ``f32[N, C, K]`` of sequences ``idx: int32[N, T]`` into per-observation input
        projections ``gates: f32[M, 3H]`` (:meth:`gate_inputs`; valid steps first, ``mask: bool[N, T]``):
        ``nn.GRUCell``'s recurrence from a zero state, the state after each sequence's last valid step read by
        the head.

        The rows run longest first in ``GRU_BLOCKS`` blocks, and a block's step is skipped (``lax.cond``)
        once all of its sequences have ended: batches of pairs are mostly padding (GridWorld's ``y`` average 36
        of 128 steps), and a padded step leaves the state as it is either way. Each step is rematerialised in the
        gradient (``jax.checkpoint``): the scan then keeps only the states, not every gate of every block, and
        the paper space's gradient took 250 instead of 460 ms (GridWorld, batch 256; ``docs/performance.md``, "The paper
        space's training")."""
        cfg = self.config
        cell = self._gru_params()
        h_kernel = jnp.concatenate([cell[g]["kernel"] for g in ("hr", "hz", "hn")], axis=1)  # f32[H, 3H]
        h_bias = jnp.concatenate([jnp.zeros((2 * cfg.gru_size,), h_kernel.dtype), cell["hn"]["bias"]])

        def advance(h, x, valid):  # f32[n, H], f32[n, 3H], bool[n]
            xr, xz, xn = jnp.split(x, 3, axis=-1)
            hr, hz, hn = jnp.split(h @ h_kernel + h_bias, 3, axis=-1)
            r = jax.nn.sigmoid(xr + hr)
            z = jax.nn.sigmoid(xz + hz)
            n = jnp.tanh(xn + r * hn)
            return jnp.where(valid[:, None], (1.0 - z) * n + z * h, h)

        rows, steps = idx.shape
        lengths = mask.sum(axis=1)  # int32[N]
        order = jnp.argsort(-lengths, stable=True)  # longest first
        xs = gates[idx[order].T]  # f32[T, N, 3H]
        valid = mask[order].T  # bool[T, N]
        per_block = -(-rows // GRU_BLOCKS)
        bounds = [(a, min(a + per_block, rows)) for a in range(0, rows, per_block)]
        longest = lengths[order][jnp.array([a for a, _ in bounds])]  # int32[blocks]: each block's longest

        def step(hs, inputs):
            x, v, t = inputs
            out = []
            for i, ((a, b), h) in enumerate(zip(bounds, hs)):
                out.append(jax.lax.cond(t < longest[i], lambda h, a=a, b=b: advance(h, x[a:b], v[a:b]),
                                        lambda h: h, h))  # fmt: skip
            return tuple(out), None

        h0 = tuple(jnp.zeros((b - a, cfg.gru_size), gates.dtype) for a, b in bounds)
        hs, _ = jax.lax.scan(jax.checkpoint(step), h0, (xs, valid, jnp.arange(steps)))
        carry = jnp.concatenate(hs)[jnp.argsort(order)]  # f32[N, H] in the rows' own order
        return self.head(carry).reshape(-1, cfg.num_categoricals, cfg.num_classes)

    def logits(self, feats, mask):
        """Categorical logits ``f32[N, C, K]`` of sequences of features ``f32[N, T, F]`` (valid steps first), by
        flax's ``nn.RNN(nn.GRUCell)``: encoding goals, without a gradient, this is faster than
        :meth:`logits_of_gates` where sequences are short (1,024 rows of 8 steps: 19 against 32 ms), and the
        same function (``tests/test_goals.py``)."""
        carry, _ = self.gru(feats, seq_lengths=mask.sum(axis=1).astype(jnp.int32))
        return self.head(carry).reshape(-1, self.config.num_categoricals, self.config.num_classes)

    def _gru_params(self):
        """The parameters of ``self.gru``'s cell (flax's ``nn.RNN(nn.GRUCell)``, which :meth:`logits` runs):
        ``{"ir", "iz", "in", "hr", "hz", "hn": {"kernel", "bias"}}``."""
        return self.gru.variables["params"]["cell"]

    def energy_logit(self, x, y):
        """``f32[...]``: the energy's pre-sigmoid logit for goals ``x, y: f32[..., G]``."""
        return self.energy_mlp(jnp.concatenate([x, y], axis=-1))[..., 0]

    def decode(self, g):
        return self.decoder(g)

    def __call__(self, obs, mask):  # for init: touches every submodule
        logits = self.logits(self.features(obs), mask)
        g = jax.nn.one_hot(jnp.argmax(logits, -1), logits.shape[-1]).reshape(logits.shape[0], -1)
        return self.energy_logit(g, g), self.decode(g)


def mix_uniform(logits, unimix: float):
    """Log-probabilities ``f32[..., K]`` of ``(1 - unimix) softmax(logits) + unimix / K``: every class keeps at least
    ``unimix / K`` of the mass, so that a saturated categorical still passes a gradient."""
    if not unimix:
        return jax.nn.log_softmax(logits, axis=-1)
    probs = (1.0 - unimix) * jax.nn.softmax(logits, axis=-1) + unimix / logits.shape[-1]
    return jnp.log(probs)


def straight_through(key, logits):
    """One-hot samples ``f32[N, C, K]`` of the categoricals with the gradient of their probabilities."""
    probs = jax.nn.softmax(logits, axis=-1)
    sample = jax.nn.one_hot(jax.random.categorical(key, logits), logits.shape[-1])
    return probs + jax.lax.stop_gradient(sample - probs)


def mode(logits):
    """The most likely one-hot code ``f32[N, C, K]``."""
    return jax.nn.one_hot(jnp.argmax(logits, axis=-1), logits.shape[-1])


def categorical_kl(logits):
    """``f32[N, C]``: KL(q || uniform) of each categorical of each row, in nats."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return jnp.sum(jnp.exp(logp) * (logp + jnp.log(logits.shape[-1])), axis=-1)


def kl_to_uniform(logits):
    """Mean over rows of the summed KL(q || uniform) of the categoricals, in nats."""
    return jnp.mean(jnp.sum(categorical_kl(logits), axis=-1))


def free_bits_kl(logits, bound):
    """Mean over rows of ``sum_c max(KL_c, bound)``: each categorical's KL to uniform costs nothing (and passes no
    gradient) below ``bound`` nats."""
    return jnp.mean(jnp.sum(jnp.maximum(categorical_kl(logits), bound), axis=-1))


def usage_deficit(logits):
    """``sum_c (log K - H(mean_n softmax(logits_nc)))`` in nats: 0 when every code of every categorical is used
    equally often across the batch, ``C log K`` when each categorical always picks one code."""
    usage = jnp.mean(jax.nn.softmax(logits, axis=-1), axis=0)  # f32[C, K]
    entropy = -jnp.sum(usage * jnp.log(usage + 1e-12), axis=-1)  # f32[C]
    return jnp.sum(jnp.log(logits.shape[-1]) - entropy)


class PaperGoalSpace(GoalSpace):
    """The paper's goal space as the paper writes it (and, with ``PaperUsageConfig``, the ``paper_usage``
    variant)."""

    kind = "paper"

    def __init__(self, config: PaperConfig, obs_shape: tuple[int, ...]):
        super().__init__(config, obs_shape)
        self.kind = type(config).kind  # "paper" or "paper_usage"
        self.goal_dim = config.num_categoricals * config.num_classes
        self.net = PaperNet(config, self.obs_shape)
        self.sampler = PairSampler(config.pairs)

    def init(self, key: jax.Array):
        obs = jnp.zeros((1, 2) + self.obs_shape, jnp.float32)
        return self.net.init(key, obs, jnp.ones((1, 2), bool))

    def features(self, params, obs):
        return self.net.apply(params, obs, method=PaperNet.features)

    def _code_logits(self, params, feats, mask):
        return self.net.apply(params, feats, mask, method=PaperNet.logits)

    def _gate_logits(self, params, gates, idx, mask):
        return self.net.apply(params, gates, idx, mask, method=PaperNet.logits_of_gates)

    def pool(self, params, feats, mask):
        logits = self._code_logits(params, feats, mask)
        return mode(logits).reshape(logits.shape[0], -1)  # the uniform mix moves no argmax

    def log_energy(self, params, x, y):
        logit = self._energy_logits(params, x, y)
        return jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit)

    def energy(self, params, x, y):
        return jax.nn.sigmoid(self._energy_logits(params, x, y))

    def mix(self, logits):
        """The categoricals' logits with the uniform mix (``config.unimix``) applied: what is sampled and coded."""
        return mix_uniform(logits, self.config.unimix)

    def code_probs(self, params, obs):
        """``f32[N, C, K]``: the categoricals' probabilities of single observations ``obs: [N, *obs_shape]``."""
        feats = self.features(params, obs[:, None])
        return jnp.exp(self.mix(self._code_logits(params, feats, jnp.ones(obs.shape[:1] + (1,), bool))))

    def warmup_weights(self, step):
        """``(reconstruction weight, KL weight, KL bound)`` at ``step`` env steps: the bound (nats per categorical)
        of ``free_bits``, 0 under ``fade``."""
        cfg = self.config
        progress = jnp.clip(step / max(cfg.warmup_env_steps, 1), 0.0, 1.0)  # 0 -> 1 over the warm-up
        warm = step < cfg.warmup_env_steps
        recon = jnp.where(warm, cfg.recon_weight, cfg.recon_after_warmup).astype(jnp.float32)
        if cfg.kl_schedule == "fade":
            return recon, jnp.float32(cfg.kl_weight) * (1.0 - progress), jnp.float32(0.0)
        return recon, jnp.float32(cfg.kl_weight), jnp.float32(cfg.kl_bound) * progress

    def loss(self, params, traj_obs, traj_ids, key, step):
        """The BCE of the energy on subset pairs, plus, during the warm-up, the reconstruction of single
        observations from their codes and the KL of the codes to uniform (A.4). ``loss_recon`` is 0 after the
        warm-up: not computed there, where its weight ``w_recon`` is 0."""
        cfg = self.config
        k_pairs, k_x, k_y, k_single, k_pick = jax.random.split(key, 5)
        pairs = self.sampler(k_pairs, traj_ids, cfg.batch_size)
        feats = self.features(params, traj_obs)  # f32[B, L, F]: each observation once
        flat = self.net.apply(params, feats.reshape(-1, feats.shape[-1]), method=PaperNet.gate_inputs)  # f32[BL, 3H]
        logits_x = self._gate_logits(params, flat, pairs.x_idx, pairs.x_mask)  # f32[N, C, K]
        logits_y = self._gate_logits(params, flat, pairs.y_idx, pairs.y_mask)
        n = cfg.batch_size
        logits_x, logits_y = self.mix(logits_x), self.mix(logits_y)
        gx = straight_through(k_x, logits_x).reshape(n, -1)
        gy = straight_through(k_y, logits_y).reshape(n, -1)
        logit = self.net.apply(params, gx, gy, method=PaperNet.energy_logit)  # f32[N]
        bce = bce_from_log(jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit), pairs.label)

        # Warm-up: reconstruct single observations from their goals; pull the categoricals towards uniform.
        pick = jax.random.randint(k_pick, (n,), 0, flat.shape[0])
        single_logits = self.mix(self._gate_logits(params, flat, pick[:, None], jnp.ones((n, 1), bool)))
        g_single = straight_through(k_single, single_logits).reshape(n, -1)
        w_recon, w_kl, kl_bound = self.warmup_weights(step)

        def reconstruction():  # f32[]: per observation, a unit-variance Gaussian NLL summed, or a mean square
            target = traj_obs.reshape((-1,) + self.obs_shape)[pick]
            if target.dtype == jnp.uint8:
                target = target.astype(jnp.float32) / 255.0
            err = jnp.square(self.net.apply(params, g_single, method=PaperNet.decode) - target).reshape(n, -1)
            return jnp.mean(0.5 * jnp.sum(err, axis=1)) if cfg.recon_reduction == "sum" else jnp.mean(err)

        # Where its weight is 0, so is its gradient: the decoder (most of an image update) is skipped.
        recon = jax.lax.cond(w_recon > 0, reconstruction, lambda: jnp.float32(0.0))
        all_logits = jnp.concatenate([logits_x, logits_y, single_logits])
        kl = kl_to_uniform(all_logits)
        kl_loss = free_bits_kl(all_logits, kl_bound) if cfg.kl_schedule == "free_bits" else kl
        usage = usage_deficit(all_logits)
        total = bce + w_recon * recon + w_kl * kl_loss + cfg.usage_weight * usage
        metrics = {"loss_bce": bce, "loss_recon": recon, "kl_uniform": kl, "usage_deficit": usage,
                   "loss_kl": kl_loss, "w_recon": w_recon, "w_kl": w_kl, "kl_bound": kl_bound,
                   "code_entropy": jnp.log(jnp.float32(cfg.num_classes)) - kl / cfg.num_categoricals}  # fmt: skip
        metrics.update(pair_metrics(jax.nn.sigmoid(logit), pairs))
        return total, metrics

    def _ascend(self, params, objective, key):
        """The best of ``join_starts`` gradient ascents (Adam, ``join_steps`` of ``join_lr``) of ``objective:
        f32[S, G] -> f32[S]`` over relaxed (softmax) codes, as a one-hot goal ``f32[G]``."""
        cfg = self.config
        starts = cfg.join_starts
        z0 = jax.random.normal(key, (starts, cfg.num_categoricals, cfg.num_classes))
        opt = optax.adam(cfg.join_lr)

        def relaxed(z):
            return jax.nn.softmax(z, axis=-1).reshape(starts, -1)

        def step(carry, _):
            z, state = carry
            grad = jax.grad(lambda z: -objective(relaxed(z)).sum())(z)
            updates, state = opt.update(grad, state)
            return (optax.apply_updates(z, updates), state), None

        (z, _), _ = jax.lax.scan(step, (z0, opt.init(z0)), None, length=cfg.join_steps)
        goals = mode(z).reshape(starts, -1)  # f32[S, G]
        return goals[jnp.argmax(objective(goals))]

    def join(self, params, goals, key, mask=None):
        """Ascent on ``sum_{i in mask} log E(g_i, g) + minimality * |mask| * mean_{j not in mask} log(1 - E(g_j,
        g))`` (the second term only where some goals lie outside ``mask``)."""
        inside = masked_or_all(goals, mask).astype(jnp.float32)  # f32[n]
        outside = 1.0 - inside
        weight = self.config.join_minimality * inside.sum() / jnp.maximum(outside.sum(), 1.0)

        feats = self.reward_goal_features(params, goals)  # f32[n, hidden]: the goals' half of the first layer, once

        def objective(g):  # f32[S, G] -> f32[S]
            log_e, log_not_e = jax.vmap(lambda t: self.reward_log_energy(params, feats, t[None], None))(g)  # [S, n]
            return jnp.sum(inside * log_e, axis=1) + weight * jnp.sum(outside * log_not_e, axis=1)

        g = self._ascend(params, objective, key)
        return g, self.energy(params, goals, g[None])

    def meet(self, params, goals, key, mask=None):
        """Ascent on ``sum_{i in mask} log E(g, g_i)``."""
        inside = masked_or_all(goals, mask).astype(jnp.float32)

        def objective(g):
            return jnp.sum(inside * self.log_energy(params, g[:, None], goals[None])[0], axis=1)

        g = self._ascend(params, objective, key)
        return g, self.energy(params, g[None], goals)

    def generator_head(self, raw, key, scale):
        cfg = self.config
        logits = raw.reshape(-1, cfg.num_categoricals, cfg.num_classes)
        code = straight_through(key, logits) if key is not None else mode(logits)
        return code.reshape(raw.shape[0], -1)

    def reward_goal_features(self, params, goals):
        """The energy MLP's first layer is linear in ``[x, y]``: its ``x`` half of every data goal, ``f32[N, hidden]``,
        is computed once, so that each generator update runs only the rest of the MLP."""
        first = params["params"]["energy_mlp"]["Dense_0"]
        return goals @ first["kernel"][: self.goal_dim]

    def reward_log_energy(self, params, goals, target, calibration):
        """:meth:`log_energy` of data goals, given as :meth:`reward_goal_features` rows, under ``target: f32[1, G]``."""
        layers = params["params"]["energy_mlp"]
        first = layers["Dense_0"]
        h = goals + target @ first["kernel"][self.goal_dim :] + first["bias"]  # f32[N, hidden]
        for i in range(1, len(layers)):
            dense = layers[f"Dense_{i}"]
            h = nn.relu(h) @ dense["kernel"] + dense["bias"]
        logit = h[..., 0]  # f32[N]
        return jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit)

    def _energy_logits(self, params, x, y):
        x, y = jnp.broadcast_arrays(x, y)
        return self.net.apply(params, x, y, method=PaperNet.energy_logit)
