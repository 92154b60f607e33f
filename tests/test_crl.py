"""Contrastive RL: a tiny run that must learn, relabeling within episodes, free bits, temperature, goal spaces."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from envs.core import BoxActions, DiscreteActions
from learn.crl import (
    CRLConfig,
    LossConfig,
    NetworkConfig,
    Trainer,
    env_steps,
    make_evaluate,
    make_train,
    preset,
    random_success,
)
from learn.crl import buffer as rb
from learn.crl.losses import actor_loss, alpha_loss, kl_to_uniform
from learn.crl.networks import every_discrete_action, init_params, make_nets
from learn.goals.base import GoalSpace

TINY = preset("gridworld", "tiny")


# ------------------------------------------------------------------------------------------ a stand-in goal space
class MeanLinearGoals(GoalSpace):
    """A minimal goal space: a linear map of the mean observation of the valid steps."""

    kind = "mean_linear"

    def __init__(self, goal_dim: int = 8, obs_shape: tuple[int, ...] = (32,)):
        super().__init__(None, obs_shape)
        self.goal_dim = goal_dim

    def init(self, key):
        return {"w": 0.3 * jax.random.normal(key, (self.obs_shape[0], self.goal_dim)), "b": jnp.zeros(self.goal_dim)}

    def features(self, params, obs):
        return obs

    def pool(self, params, obs, mask):
        m = mask[..., None].astype(jnp.float32)  # f32[N, T, 1]
        mean = jnp.sum(obs * m, axis=1) / jnp.maximum(jnp.sum(m, axis=1), 1.0)  # f32[N, R]
        return mean @ params["w"] + params["b"]

    def log_energy(self, params, x, y):
        logit = -jnp.sum((x - y) ** 2, axis=-1)
        return jax.nn.log_sigmoid(logit), jax.nn.log_sigmoid(-logit)

    def loss(self, params, traj_obs, traj_ids, key, step):
        half = traj_obs.shape[1] // 2
        ones = jnp.ones(traj_obs.shape[:1] + (half,), bool)
        a = self.encode(params, traj_obs[:, :half], ones)
        b = self.encode(params, traj_obs[:, half : 2 * half], ones)
        pos = jnp.mean(jnp.sum((a - b) ** 2, -1))
        neg = jnp.mean(jax.nn.relu(1.0 - jnp.sum((a - jnp.roll(b, 1, axis=0)) ** 2, -1)))
        return pos + neg, {"pos": pos, "neg": neg}


# ------------------------------------------------------------------------------------------------ the tiny run
@pytest.fixture(scope="module")
def tiny_run():
    """Train the tiny config (one 5x5 room, episodes of 10) for a few hundred thousand env steps, seeded."""
    init, update = make_train(TINY)
    state = init(jax.random.key(0))
    history = []
    for _ in range(36):
        state, metrics = update(state)
        history.append({k: float(v) for k, v in metrics.items()})
    success = float(make_evaluate(Trainer(TINY), num_episodes=512)(state.params, state.goal_params, jax.random.key(7)))
    return state, history, success


def test_tiny_run_learns(tiny_run):
    state, history, success = tiny_run
    floor = random_success(TINY)
    assert 0.1 < floor < 0.35
    assert success >= max(0.8, floor + 0.45), (success, floor)
    assert history[-1]["critic_loss"] < history[0]["critic_loss"]
    assert all(np.isfinite(v) for h in history for v in h.values())
    assert env_steps(TINY, state.updates) == 36 * TINY.updates_per_chunk * TINY.env_steps_per_update


def test_relabeled_goals_of_a_real_run_are_own_future(tiny_run):
    state, _, _ = tiny_run
    buf = state.buffer
    batch = rb.sample_batch(buf, jax.random.key(3), 512, TINY.episode_length, 0.9)
    goal_rows = (batch.row + batch.offset) % buf.capacity
    assert np.array_equal(buf.episode[goal_rows, batch.env], buf.episode[batch.row, batch.env])
    assert np.array_equal(batch.goal_obs[:, 0], buf.next_obs[goal_rows, batch.env])
    assert int(batch.offset.min()) >= 0 and int(batch.offset.max()) < TINY.episode_length
    assert int(batch.offset.max()) > 0


# ---------------------------------------------------------------------------------- relabeling on a crafted ring
def crafted_buffer(capacity=64, num_envs=3, steps=160, seed=0):
    """A ring written in chunks of 4 with random episode lengths; ``obs = (time, env, episode)``, the identity of
    a reached observation ``10 * time + env``."""
    rng = np.random.default_rng(seed)
    buf = rb.init_buffer(capacity, num_envs, (3,), jnp.float32, (), jnp.int32)
    episode = np.zeros(num_envs, np.int32)
    left = rng.integers(1, 12, num_envs)
    for t0 in range(0, steps, 4):
        obs, nxt, ids = np.zeros((4, num_envs, 3), np.float32), np.zeros((4, num_envs, 3), np.float32), []
        for i in range(4):
            t = t0 + i
            obs[i] = np.stack([np.full(num_envs, t), np.arange(num_envs), episode], 1)
            nxt[i] = np.stack([np.full(num_envs, t + 1), np.arange(num_envs), episode], 1)
            ids.append(episode.copy())
            left -= 1
            done = left == 0
            episode = episode + done
            left = np.where(done, rng.integers(1, 12, num_envs), left)
        buf = rb.insert(buf, jnp.asarray(obs), jnp.zeros((4, num_envs), jnp.int32), jnp.asarray(nxt),
                        jnp.asarray(np.stack(ids)), next_ids=jnp.asarray(nxt[..., 0] * 10 + nxt[..., 1], jnp.int32))
    return buf


@pytest.mark.parametrize("steps", [40, 160])  # before and after the ring wraps
def test_goals_and_sequences_stay_in_episode_and_future(steps):
    buf = crafted_buffer(steps=steps)
    batch = rb.sample_batch(buf, jax.random.key(steps), 1024, 12, 0.9, max_seq_len=5, seq_fraction=0.5)
    src = np.asarray(batch.obs)  # (time, env, episode) of s_t
    goal, mask = np.asarray(batch.goal_obs), np.asarray(batch.goal_mask)
    assert mask[:, 0].all()
    assert (np.diff(mask.astype(int), axis=1) <= 0).all()  # valid steps are a prefix
    assert (mask.sum(1) > 1).any() and (mask.sum(1) == 1).any()
    for j in range(mask.shape[1]):
        valid = mask[:, j]
        assert (goal[valid, j, 2] == src[valid, 2]).all()  # same episode
        assert (goal[valid, j, 1] == src[valid, 1]).all()  # same env
        assert (goal[valid, j, 0] == src[valid, 0] + 1 + np.asarray(batch.offset)[valid] + j).all()  # future
    # A sequence is cut exactly where its episode ends: the next stored step belongs to another episode.
    cut = mask.sum(1) < np.asarray(batch.seq_len).max()
    assert cut.any()


def test_goal_model_windows_never_cross_episodes():
    buf = crafted_buffer(steps=160)
    traj, ids = map(np.asarray, rb.sample_trajectories(buf, jax.random.key(1), 512, 10))
    assert (ids == traj[:, :, 0] * 10 + traj[:, :, 1]).all()  # each observation's identity travels with it
    assert (traj[:, :, 2] == traj[:, :1, 2]).all()  # one episode per window
    assert (traj[:, :, 1] == traj[:, :1, 1]).all()
    steps = np.diff(traj[:, :, 0], axis=1)
    assert np.isin(steps, [0, 1]).all()  # consecutive, then the last observation repeated
    assert (np.diff((steps == 0).astype(int), axis=1) >= 0).all()  # repeats only at the end


# -------------------------------------------------------------------------------------- actor and temperature
def _constant_q_params(nets, key, obs, goal, loss):
    """Parameters whose critic gives every action the same Q (phi ignores its inputs)."""
    params = init_params(nets, key, obs, goal, loss)
    zero_sa = jax.tree.map(jnp.zeros_like, params.sa)
    return params.replace(sa=zero_sa)


@pytest.mark.parametrize("hidden, layer_norm", [((32,), False), ((48, 16), False), ((48, 16), True)])
def test_phi_of_every_action_is_phi_of_each_one_hot(hidden, layer_norm):
    config = NetworkConfig(critic_hidden=hidden, actor_hidden=(8,), repr_dim=5, layer_norm=layer_norm)
    nets = make_nets(config, DiscreteActions(4))
    feat = jax.random.normal(jax.random.key(0), (7, 6))  # f32[B, F]
    sa = nets.sa.init(jax.random.key(1), feat, jnp.zeros((7, 4)))
    sa = jax.tree.map(lambda x: x + 0.1 * jax.random.normal(jax.random.key(2), x.shape), sa)  # nonzero biases
    got = every_discrete_action(nets.sa, sa, feat, 4)  # f32[B, n, K]
    one_hot = jnp.broadcast_to(jnp.eye(4)[None], (7, 4, 4))
    want = nets.sa.apply(sa, jnp.broadcast_to(feat[:, None], (7, 4, 6)), one_hot)
    assert got.shape == (7, 4, 5)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="first layer takes 10 inputs"):
        every_discrete_action(nets.sa, sa, feat, 3)


def test_action_specs_say_what_they_are():
    """Learners ask a spec's ``discrete``, ``shape`` and ``dtype``, never its class."""
    assert DiscreteActions(4).discrete and DiscreteActions(4).shape == () and DiscreteActions(4).dtype == jnp.int32
    box = BoxActions(3)
    assert not box.discrete and box.shape == (3,) and box.dtype == jnp.float32
    assert box == BoxActions(3) and [f.name for f in dataclasses.fields(box)] == ["dim", "low", "high"]
    for spec in (DiscreteActions(4), box):
        action = spec.sample(jax.random.key(0), 2)
        assert action.shape == (2, *spec.shape) and action.dtype == spec.dtype


def test_free_bits_kl_moves_down_only_above_the_bound():
    loss = LossConfig(free_bits=1.0, kl_coef=1.0)
    nets = make_nets(NetworkConfig(critic_hidden=(32,), actor_hidden=(32,)), DiscreteActions(4))
    obs, goal = jax.random.normal(jax.random.key(0), (64, 6)), jax.random.normal(jax.random.key(1), (64, 6))
    params = _constant_q_params(nets, jax.random.key(2), obs, goal, loss)
    # Near-uniform initial policy: KL below 1 nat, so the loss has no gradient at all (Q is flat too).
    grads = jax.grad(lambda a: actor_loss(nets, a, params, obs, goal, None, loss)[0])(params.actor)
    assert float(jnp.mean(kl_to_uniform(nets.actor.apply(params.actor, obs, goal)))) < 1.0
    assert float(optax.tree.norm(grads)) < 1e-6
    # A peaked policy (last layer scaled up): KL above 1 nat (at most log 4 = 1.39 nats for 4 actions); Adam on
    # the actor loss brings it down to about the bound.
    actor = jax.tree_util.tree_map_with_path(
        lambda p, x: x * 30.0 if "Dense_1" in jax.tree_util.keystr(p) else x, params.actor)
    kl = lambda a: float(jnp.mean(kl_to_uniform(nets.actor.apply(a, obs, goal))))
    kl0 = kl(actor)
    assert kl0 > 1.2
    tx = optax.adam(3e-3)
    opt = tx.init(actor)
    # The critic's parameters and the batch are arguments, not closed-over constants: jaxlib 0.10.2's CPU
    # executables sometimes compute NaN from embedded constants (docs/traps.md, "Closed-over arrays").
    step = jax.jit(lambda a, o, p, s, g: tx.update(
        jax.grad(lambda a: actor_loss(nets, a, p, s, g, None, loss)[0])(a), o, a))
    for _ in range(300):
        updates, opt = step(actor, opt, params, obs, goal)
        actor = optax.apply_updates(actor, updates)
    assert kl(actor) < min(kl0 - 0.15, 1.1)
    assert kl(actor) > 0.85  # it stops near the bound instead of going to uniform


def test_entropy_temperature_follows_the_target():
    loss = LossConfig(target_entropy=0.0)
    nets = make_nets(NetworkConfig(critic_hidden=(32,), actor_hidden=(32,)), BoxActions(2))
    obs, goal = jax.random.normal(jax.random.key(0), (128, 6)), jax.random.normal(jax.random.key(1), (128, 6))
    params = init_params(nets, jax.random.key(2), obs, goal, loss)

    def log_prob_with_log_std(log_std):
        """Log-probs of samples of a policy with mean 0 and the given log-std everywhere."""

        def set_last(path, x):
            name = jax.tree_util.keystr(path)
            if "Dense_1" not in name:
                return x
            return jnp.zeros_like(x).at[2:].set(log_std) if "bias" in name else jnp.zeros_like(x)

        actor = jax.tree_util.tree_map_with_path(set_last, params.actor)
        _, metrics = actor_loss(nets, actor, params, obs, goal, jax.random.key(3), loss)
        return metrics["log_prob"]  # f32[B]

    tx = optax.adam(1e-2)
    for log_std, direction in ((-4.0, +1), (-0.2, -1)):  # entropy below / above the target 0
        log_prob = log_prob_with_log_std(log_std)
        assert float(-jnp.mean(log_prob)) * direction < 0
        log_alpha = jnp.zeros(())
        opt = tx.init(log_alpha)
        for _ in range(20):
            grad = jax.grad(alpha_loss)(log_alpha, log_prob, loss)
            updates, opt = tx.update(grad, opt, log_alpha)
            log_alpha = optax.apply_updates(log_alpha, updates)
        assert float(log_alpha) * direction > 0.1


# ------------------------------------------------------------------------------------------- goal spaces plug in
@pytest.mark.parametrize("mode", ["latent_single", "latent_sequence"])
def test_goal_space_trains_jointly(mode):
    cfg = dataclasses.replace(TINY, goals=mode, updates_per_chunk=10, max_seq_len=4)
    space = MeanLinearGoals()
    init, update = make_train(cfg, space)
    state = init(jax.random.key(0))
    before = jax.tree.map(np.asarray, state.goal_params)
    state, metrics = update(state)
    state, metrics = update(state)
    assert metrics["goal_loss"].shape == () and np.isfinite(float(metrics["goal_loss"]))
    assert "goal/pos" in metrics
    assert not np.allclose(before["w"], np.asarray(state.goal_params["w"]))
    success = make_evaluate(Trainer(cfg, space), num_episodes=32)(state.params, state.goal_params, jax.random.key(0))
    assert 0.0 <= float(success) <= 1.0


def test_goal_statistics_standardise_latent_goals():
    from learn.crl.networks import GoalStats

    key = jax.random.key(0)
    stats = GoalStats(mean=jnp.zeros(3), sq=jnp.ones(3), count=jnp.zeros(()))
    scale, offset = jnp.array([0.5, 2.0, 10.0]), jnp.array([4.0, -3.0, 50.0])
    for i in range(300):  # exact running mean over the first 1 / rate batches, then an EMA
        stats = stats.update(offset + scale * jax.random.normal(jax.random.fold_in(key, i), (256, 3)), 0.01)
    z = stats.normalise(offset + scale * jax.random.normal(jax.random.key(1), (4096, 3)))
    np.testing.assert_allclose(np.asarray(z.mean(0)), 0.0, atol=0.05)
    np.testing.assert_allclose(np.asarray(z.std(0)), 1.0, atol=0.05)


def test_fixed_goal_space_stays_fixed_and_its_goals_are_standardised():
    cfg = dataclasses.replace(TINY, goals="latent_sequence", updates_per_chunk=10, max_seq_len=4,
                              train_goal_space=False)
    space = MeanLinearGoals()
    init, update = make_train(cfg, space)
    state = init(jax.random.key(0))
    before = np.asarray(state.goal_params["w"])
    for _ in range(3):
        state, metrics = update(state)
    assert "goal_loss" not in metrics
    np.testing.assert_array_equal(before, np.asarray(state.goal_params["w"]))
    # The running statistics match the goals of the buffer's reached observations.
    goals = space.encode(state.goal_params, state.buffer.next_obs.reshape(-1, 1, 32), jnp.ones((1, 1), bool))
    np.testing.assert_allclose(np.asarray(state.params.goal_stats.mean), np.asarray(goals.mean(0)), atol=0.15)


@pytest.mark.parametrize("train_goal_space", [False, True])
def test_state_latents_are_the_goal_spaces_encoding_of_each_observation(train_goal_space):
    """``state_latent``: ``phi`` and the actor take, beside each observation, the goal space's latent of it: stored
    at insert for a fixed space, encoded in the update for a jointly trained one; the same values either way."""
    from learn.crl.losses import critic_loss

    cfg = dataclasses.replace(TINY, goals="latent_single", updates_per_chunk=4, train_goal_space=train_goal_space)
    space = MeanLinearGoals()
    trainer = Trainer(cfg, space)
    state = trainer.init(jax.random.key(0))
    for _ in range(2):
        state, _ = trainer.one(state)
    assert trainer.nets.state_latent
    buf = state.buffer
    written = int(buf.count)
    if not train_goal_space:  # features of s_t kept at insert
        np.testing.assert_allclose(np.asarray(buf.obs_feat[:written]),
                                   np.asarray(space.features(state.goal_params, buf.obs[:written])), rtol=1e-6)
    else:
        assert buf.obs_feat.shape[-1] == 0
    batch = rb.sample_batch(buf, jax.random.key(1), 64, cfg.episode_length, 0.99, features=trainer.cache_features)
    latent = trainer._obs_latents(state.goal_params, batch)  # f32[64, G]
    np.testing.assert_allclose(np.asarray(latent), np.asarray(space.encode_single(state.goal_params, batch.obs)),
                               rtol=1e-5, atol=1e-6)  # fmt: skip
    # phi's first layer takes the observation and the latent; without the latent the loss refuses.
    kernel = [x for x in jax.tree.leaves(state.params.sa) if x.ndim == 2][0]
    assert kernel.shape[0] == 32 + space.goal_dim + 4  # LiDAR + latent + one-hot action
    goal = space.encode_single(state.goal_params, batch.obs)
    critic = (state.params.encoder, state.params.sa, state.params.goal)
    with pytest.raises(ValueError, match="obs_latent"):
        critic_loss(trainer.nets, critic, state.params, batch.obs, batch.action, goal, cfg.loss)
    value, _ = critic_loss(trainer.nets, critic, state.params, batch.obs, batch.action, goal, cfg.loss,
                           obs_latent=latent)  # fmt: skip
    assert np.isfinite(float(value))


def test_presets_turn_the_state_latent_on_and_older_records_read_without_it():
    """Every preset's networks take the observation's latent; a config recorded before the field existed reads
    back without it (the networks it was trained with), so an older run is refused by a new one, not mixed."""
    from learn.records import config_differences, config_record, from_record

    assert all(preset(env, name).network.state_latent for env in ("gridworld", "maze") for name in
               ("cpu-small", "tiny", "paper", "gpu"))  # fmt: skip
    record = config_record(dataclasses.replace(TINY, goals="latent_sequence"))
    del record["network"]["state_latent"]
    assert from_record(CRLConfig, record).network.state_latent is False
    assert config_differences(record, dataclasses.replace(TINY, goals="latent_sequence")) == [
        "network.state_latent"]


def test_gridworlds_default_agent_is_tuned_and_earlier_runs_are_refused_not_mixed():
    """GridWorld's ``cpu-small`` preset (the default command's) puts a LayerNorm in the agent's networks and
    takes a random action in 70% of the collection steps; no other preset or env changes; a run recorded with an
    earlier default (no LayerNorm and 0.1, or the LayerNorm and 0.5) differs from the new one in exactly the fields
    that changed (so ``--resume`` with the new default refuses it instead of loading parameters of other networks
    or going on with another exploration)."""
    from learn.crl.config import CPU_SMALL_TUNED
    from learn.records import config_differences, config_record

    assert CPU_SMALL_TUNED == {"gridworld": {"network.layer_norm": True, "explore_epsilon": 0.7}}
    grid = preset("gridworld")
    assert grid.network.layer_norm is True and grid.explore_epsilon == 0.7
    default = CRLConfig()
    for env in ("maze", "fetchpush"):
        config = preset(env)
        assert (config.network.layer_norm, config.explore_epsilon) == (False, default.explore_epsilon)
    assert not any(preset(env, name).network.layer_norm for env in ("gridworld", "maze", "fetchpush")
                   for name in ("tiny", "paper", "gpu"))  # fmt: skip
    assert preset("gridworld", "paper").explore_epsilon == 0.0 and preset("gridworld", "tiny").explore_epsilon == 0.0
    earlier = dataclasses.replace(grid, explore_epsilon=default.explore_epsilon,
                                  network=dataclasses.replace(grid.network, layer_norm=False))  # fmt: skip
    record = config_record(earlier)
    assert sorted(config_differences(record, grid)) == ["explore_epsilon", "network.layer_norm"]
    del record["network"]["layer_norm"]  # a run recorded before the field existed
    assert sorted(config_differences(record, grid)) == ["explore_epsilon", "network.layer_norm"]
    half = config_record(dataclasses.replace(grid, explore_epsilon=0.5))  # the default of commits db9742e-246812a
    assert config_differences(half, grid) == ["explore_epsilon"]


def test_image_agents_critic_learns_at_the_cpu_small_rate():
    """The image envs' ``cpu-small`` agents train with Adam at 3e-4: the maze's (images, one shared CNN, batch
    128) tells its goals apart after 200 updates, its InfoNCE well below the ``log B`` of a collapsed critic (one
    constant logit for every pair). At 3e-3, the rate of vector observations, it sat at ``log B`` from the first
    100 updates on, on the maze and on FetchPush's images."""
    for env in ("maze", "fetchpush"):
        assert (preset(env).optim.critic_lr, preset(env).optim.actor_lr) == (3e-4, 3e-4)
    assert preset("gridworld").optim.critic_lr == 3e-3
    cfg = preset("maze")
    init, update = make_train(cfg)
    state = init(jax.random.key(0))
    for _ in range(200 // cfg.updates_per_chunk):
        state, metrics = update(state)
    assert float(metrics["critic_infonce"]) < np.log(cfg.batch_size) - 0.4, metrics


@pytest.mark.parametrize("env, goals", [("maze", "observational"), ("fetchpush", "latent_sequence")])
def test_crl_runs_on_image_and_continuous_envs(env, goals):
    """The maze: images through one shared CNN, discrete actions; FetchPush (state): continuous actions with the
    SAC temperature, and latent goals of a small lattice trained jointly."""
    from learn.goals import LatticeConfig, make_goal_space

    cfg = dataclasses.replace(preset(env, "tiny"), goals=goals)
    space = None
    if goals != "observational":
        obs_shape = (25,)  # FetchPush's state layout
        space = make_goal_space(LatticeConfig(obs_features=32, hidden=32, lattice_dim=16, batch_size=32), obs_shape)
    init, update = make_train(cfg, space)
    state = init(jax.random.key(0))
    for _ in range(2):
        state, metrics = update(state)
    assert all(np.isfinite(float(v)) for v in metrics.values()), metrics
    encoder = jax.tree_util.tree_leaves_with_path(state.params.encoder)
    if env == "maze":  # one CNN, in the shared encoder only (phi, psi and the actor have dense layers alone)
        assert any("Conv" in jax.tree_util.keystr(p) for p, _ in encoder)
        for group in (state.params.sa, state.params.goal, state.params.actor):
            assert not any("Conv" in jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(group))
        assert state.buffer.obs.dtype == jnp.uint8
    else:
        assert not encoder and float(metrics["alpha"]) != 1.0 and "goal_loss" in metrics
    success = make_evaluate(Trainer(cfg, space), num_episodes=8)(state.params, state.goal_params, jax.random.key(1))
    assert 0.0 <= float(success) <= 1.0


def test_config_checks():
    with pytest.raises(ValueError, match="goals"):
        CRLConfig(goals="abstract")
    with pytest.raises(ValueError, match="multiple"):
        CRLConfig(buffer_capacity=1000)
    with pytest.raises(ValueError, match="needs a goal space"):
        make_train(dataclasses.replace(TINY, goals="latent_single"))
    with pytest.raises(ValueError, match="no goal space"):
        make_train(TINY, MeanLinearGoals())


# ------------------------------------------------------------------------------------------- CLI and checkpoints
def test_cli_writes_curve_and_resumes(tmp_path):
    from learn.crl.run import parse, train

    flags = ["--env", "gridworld", "--preset", "tiny", "--out", str(tmp_path), "--updates-per-chunk", "5",
             "--eval-every", "1", "--ckpt-every", "1", "--eval-episodes", "16",
             "--max-wall-s", "0"]  # the tiny preset's 60 s would cut the run short on a loaded machine
    args = parse(flags + ["--total-env-steps", str(2 * 5 * TINY.env_steps_per_update)])
    assert args.crl.updates_per_chunk == 5 and args.crl.env.layout == "one_room"
    curve, _ = train(args, verbose=False)
    assert [p["env_steps"] for p in curve] == [5 * 256, 10 * 256]
    args = parse(flags + ["--total-env-steps", str(3 * 5 * TINY.env_steps_per_update), "--resume"])
    curve, _ = train(args, verbose=False)
    saved = json.loads((tmp_path / "pretrain.json").read_text())
    assert saved == curve and [p["env_steps"] for p in saved] == [1280, 2560, 3840]
    assert all(set(p) == {"env_steps", "wall_s", "success"} for p in saved)


def test_env_step_counter_never_wraps():
    """Env steps are counted from the update counter as a Python int: past 2^31 (which the gpu preset's 8,192
    transitions per update reach after 262,144 updates) they stay exact; inside jitted code they saturate."""
    from learn.crl.trainer import traced_env_steps

    gpu = preset("gridworld", "gpu")
    assert gpu.env_steps_per_update == 8192
    boundary = 2**31 // gpu.env_steps_per_update  # updates at which an int32 counter of env steps would wrap
    for updates in (boundary - 1, boundary, boundary + 1, 10 * boundary):
        assert env_steps(gpu, np.int32(updates)) == updates * 8192 > 0
    traced = jax.jit(lambda u: traced_env_steps(gpu, u))
    assert int(traced(jnp.int32(boundary - 1))) == (boundary - 1) * 8192
    assert int(traced(jnp.int32(10 * boundary))) == (2**31 - 1) // 8192 * 8192  # saturates, stays positive
