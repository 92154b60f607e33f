"""``make_train(config, goal_space=None) -> (init, update)``: contrastive RL as one jitted, donated update.

``update(state)`` scans ``updates_per_chunk`` times over [collect ``steps_per_update`` env steps over the
batched envs with the policy conditioned on the env's goal -> insert them into the replay buffer -> one SGD step
of the critic, the actor, the temperature and (when there is one) the goal space]. Goals:

- no goal space (``goals="observational"``): the agent's goals are raw observations, the env's ``goal`` when
  collecting, a future observation of the same episode when relabeling;
- a goal space (``goals="latent_single"`` / ``"latent_sequence"``): goals are ``goal_space.encode`` of a
  length-1 sequence (the env's ``goal``, or a future observation) or, for a fraction of the relabeled goals in
  ``latent_sequence`` mode, of a future sequence of random length within the episode. The goal space trains
  jointly in the same update on its own ``loss`` (own Adam); CRL gradients do not flow into it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs
from envs.core import DiscreteActions
from learn.crl import buffer as rb
from learn.crl import sharding as shd
from learn.crl.config import CRLConfig
from learn.crl.losses import (
    CRLParams,
    actor_loss,
    alpha_loss,
    critic_loss,
    init_params,
    make_nets,
    policy_action,
)
from learn.crl.networks import unscale_action
from learn.goal_space import GoalSpace


@struct.dataclass
class TrainState:
    """Everything ``update`` carries (donated): env, buffer, parameters, optimisers, counters."""

    env_state: object
    episode_id: jax.Array  # int32[E]: id of each env's current episode
    buffer: rb.Buffer
    params: CRLParams
    goal_params: object  # the goal space's parameters (an empty dict without one)
    opt_critic: optax.OptState
    opt_actor: optax.OptState
    opt_alpha: optax.OptState
    opt_goal: optax.OptState
    key: jax.Array
    updates: jax.Array  # int32[]: SGD steps done
    env_steps: jax.Array  # int32[]: env transitions collected (over all envs)


def make_env(config: CRLConfig, num_envs: int, evaluation: bool = False):
    """The configured env with a batch of ``num_envs`` (``evaluation``: with the evaluation episode length)."""
    return envs.make(config.env, num_envs=num_envs, **(config.eval_env_kwargs if evaluation else config.env_kwargs))


class GoalEncoding:
    """How observations become the goals the agent is conditioned on (raw, or through a goal space)."""

    def __init__(self, goal_space: GoalSpace | None):
        self.goal_space = goal_space

    def single(self, goal_params, obs: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of single observations ``f32[N, *obs]``."""
        if self.goal_space is None:
            return obs
        mask = jnp.ones(obs.shape[:1] + (1,), bool)
        return self.goal_space.encode(goal_params, obs[:, None], mask)

    def sequence(self, goal_params, obs: jax.Array, mask: jax.Array) -> jax.Array:
        """Goals ``f32[N, G]`` of padded sequences ``obs: f32[N, S, *obs]``, ``mask: bool[N, S]``."""
        if self.goal_space is None:
            return obs[:, 0]
        return self.goal_space.encode(goal_params, obs, mask)


def _check(config: CRLConfig, goal_space: GoalSpace | None) -> None:
    if config.goals == "observational" and goal_space is not None:
        raise ValueError('goals="observational" conditions on raw observations: pass no goal space')
    if config.goals != "observational" and goal_space is None:
        raise ValueError(f"goals={config.goals!r} needs a goal space")
    if config.max_seq_len > config.episode_length:
        raise ValueError(f"max_seq_len ({config.max_seq_len}) must be <= episode_length ({config.episode_length})")


def _adam(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(lr))


def make_agent(config: CRLConfig, goal_space: GoalSpace | None = None):
    """The static pieces shared by training and evaluation: env spec, nets and goal encoding."""
    _check(config, goal_space)
    env = make_env(config, config.num_envs)
    spec = env.spec
    nets = make_nets(config.network, spec.actions, len(spec.obs_shape), obs_goals=goal_space is None)
    return env, nets, GoalEncoding(goal_space)


def make_train(
    config: CRLConfig, goal_space: GoalSpace | None = None, goal_params=None, mesh: jax.sharding.Mesh | None = None
) -> tuple[Callable[[jax.Array], TrainState], Callable[[TrainState], tuple[TrainState, dict]]]:
    """``init(key) -> TrainState`` and the jitted, state-donating ``update(state) -> (state, metrics)``.

    ``goal_params``: start the goal space from these (e.g. pretrained on diverse data) instead of a fresh init.

    ``mesh``: data-parallel over its ``"data"`` axis (``learn.crl.sharding``: envs, buffer and SGD batch split,
    parameters replicated, env steps under ``shard_map``); ``None`` or one device: the single-device program.

    ``metrics`` are means over the chunk's SGD steps, plus ``episodes`` / ``successes`` (training episodes
    that ended / reached their goal during the chunk) and the counters ``updates`` and ``env_steps``.
    """
    env, nets, goals = make_agent(config, goal_space)
    spec = env.spec
    discrete = isinstance(spec.actions, DiscreteActions)
    has_ids = hasattr(env, "observation_ids")
    num_envs, horizon = config.num_envs, config.episode_length
    max_seq = config.max_seq_len if config.goals == "latent_sequence" else 1
    seq_fraction = config.seq_fraction if config.goals == "latent_sequence" else 0.0
    opt = config.optim
    tx_critic = _adam(opt.critic_lr, opt.max_grad_norm)
    tx_actor = _adam(opt.actor_lr, opt.max_grad_norm)
    tx_alpha = optax.adam(opt.alpha_lr)
    tx_goal = _adam(opt.goal_lr, opt.max_grad_norm)
    dp = shd.DataParallel(mesh)
    env_step = env.step
    if dp.mesh is not None:  # each device steps its own envs (Warp kernels cannot be split by GSPMD)
        shd.check_divisible(dp.mesh, num_envs=num_envs, batch_size=config.batch_size)
        if goal_space is not None and config.train_goal_space:
            shd.check_divisible(dp.mesh, goal_batch_size=config.goal_batch_size)
        local = config.env_kwargs | ({"shard": False} if config.env == "fetchpush" else {})  # no nested mesh
        env_step = shd.shard_envs(envs.make(config.env, num_envs=num_envs // dp.size, **local).step, dp.mesh)

    def init(key: jax.Array) -> TrainState:
        k_env, k_goal, k_params, k_state = jax.random.split(key, 4)
        env_state = env.reset(k_env)
        params0 = goal_params if goal_params is not None else ({} if goal_space is None else goal_space.init(k_goal))
        goal = goals.single(params0, env_state.goal)  # f32[E, G]
        params = init_params(nets, k_params, env_state.obs, goal, config.loss)
        action_shape = () if discrete else (spec.actions.dim,)
        buffer = rb.init_buffer(config.buffer_capacity, num_envs, spec.obs_shape, spec.obs_dtype, action_shape,
                                jnp.int32 if discrete else jnp.float32)
        return TrainState(
            env_state=env_state,
            episode_id=jnp.zeros((num_envs,), jnp.int32),
            buffer=buffer,
            params=params,
            goal_params=params0,
            opt_critic=tx_critic.init((params.encoder, params.sa, params.goal)),
            opt_actor=tx_actor.init(params.actor),
            opt_alpha=tx_alpha.init(params.log_alpha),
            opt_goal=tx_goal.init(params0),
            key=k_state,
            updates=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
        )

    def collect(state: TrainState, key: jax.Array):
        """``steps_per_update`` env steps under the policy conditioned on the env's goal."""

        def step(carry, key):
            env_state, episode_id = carry
            goal = goals.single(state.goal_params, env_state.goal)  # f32[E, G]
            k_pi, k_eps, k_rand = jax.random.split(key, 3)
            action, stored = policy_action(nets, state.params, env_state.obs, goal, k_pi, False)
            if config.explore_epsilon > 0:
                explore = jax.random.uniform(k_eps, (num_envs,)) < config.explore_epsilon  # bool[E]
                rand = spec.actions.sample(k_rand, num_envs)
                if discrete:
                    action = stored = jnp.where(explore, rand, action)
                else:
                    action = jnp.where(explore[:, None], rand, action)
                    stored = jnp.where(explore[:, None], unscale_action(spec.actions, rand), stored)
            nxt = env_step(env_state, action)
            done = nxt.terminated | nxt.truncated  # bool[E]
            ids = env.observation_ids(nxt, final=True) if has_ids else episode_id  # int32[E]
            at_goal = done & (nxt.reward > 0)  # bool[E]: an episode ending at its goal (FetchPush never terminates)
            out = (env_state.obs, stored, nxt.final_obs, episode_id, done, at_goal, ids)
            return (nxt, episode_id + done.astype(jnp.int32)), out

        keys = jax.random.split(key, config.steps_per_update)
        (env_state, episode_id), out = jax.lax.scan(step, (state.env_state, state.episode_id), keys)
        obs, stored, next_obs, episode, done, terminated, ids = out  # leading [T, E]
        buffer = dp.columns(rb.insert(state.buffer, obs, stored, next_obs, episode, ids if has_ids else None))
        stats = {"episodes": jnp.sum(done), "successes": jnp.sum(terminated)}  # episodes ending at their goal
        return state.replace(env_state=env_state, episode_id=episode_id, buffer=buffer), stats

    def sgd_step(state: TrainState, key: jax.Array):
        k_batch, k_actor, k_goal, k_traj = jax.random.split(key, 4)
        batch = dp.rows(rb.sample_batch(state.buffer, k_batch, config.batch_size, horizon, config.loss.discount,
                                        max_seq, seq_fraction))  # the global batch, split over devices
        params = state.params
        goal = jax.lax.stop_gradient(goals.sequence(state.goal_params, batch.goal_obs, batch.goal_mask))
        if nets.goal_norm:  # the statistics first, so that this batch is standardised by them as well
            params = params.replace(goal_stats=params.goal_stats.update(goal, config.network.goal_stats_rate))

        def c_loss(critic):
            return critic_loss(nets, critic, params, batch.obs, batch.action, goal, config.loss)

        critic = (params.encoder, params.sa, params.goal)
        (lc, mc), grads = jax.value_and_grad(c_loss, has_aux=True)(critic)
        updates, opt_critic = tx_critic.update(grads, state.opt_critic, critic)
        encoder, sa, goal_net = optax.apply_updates(critic, updates)

        # The actor sees some other row's goal in a fraction of rows (far goals, as at evaluation).
        k_actor, k_mix = jax.random.split(k_actor)
        use_other = jax.random.uniform(k_mix, (config.batch_size,)) < config.loss.actor_random_goals  # bool[B]
        use_other = use_other.reshape(use_other.shape + (1,) * (goal.ndim - 1))
        actor_goal = jnp.where(use_other, jnp.roll(goal, 1, axis=0), goal)  # f32[B, *goal]

        def a_loss(actor):
            return actor_loss(nets, actor, params, batch.obs, actor_goal, k_actor, config.loss)

        (la, ma), grads = jax.value_and_grad(a_loss, has_aux=True)(params.actor)
        updates, opt_actor = tx_actor.update(grads, state.opt_actor, params.actor)
        actor = optax.apply_updates(params.actor, updates)
        log_prob = ma.pop("log_prob")

        log_alpha, opt_alpha = params.log_alpha, state.opt_alpha
        metrics = {"critic_loss": lc, "actor_loss": la, **mc, **ma}
        if not discrete:
            lt, grad = jax.value_and_grad(alpha_loss)(params.log_alpha, log_prob, config.loss)
            updates, opt_alpha = tx_alpha.update(grad, state.opt_alpha, params.log_alpha)
            log_alpha = optax.apply_updates(params.log_alpha, updates)
            metrics |= {"alpha_loss": lt, "alpha": jnp.exp(log_alpha)}

        goal_params, opt_goal = state.goal_params, state.opt_goal
        if goal_space is not None and config.train_goal_space:
            traj, traj_ids = dp.rows(rb.sample_trajectories(state.buffer, k_traj, config.goal_batch_size,
                                                            config.goal_traj_len))

            def g_loss(gp):  # exact subset labels from the observations' identities where the env has them
                return goal_space.loss(gp, traj, k_goal, state.env_steps, traj_ids if has_ids else None)

            (lg, mg), grads = jax.value_and_grad(g_loss, has_aux=True)(state.goal_params)
            updates, opt_goal = tx_goal.update(grads, state.opt_goal, state.goal_params)
            goal_params = optax.apply_updates(state.goal_params, updates)
            metrics |= {"goal_loss": lg, **{f"goal/{k}": v for k, v in mg.items()}}

        new_params = params.replace(encoder=encoder, sa=sa, goal=goal_net, actor=actor, log_alpha=log_alpha)
        state = state.replace(params=new_params, goal_params=goal_params, opt_critic=opt_critic,
                              opt_actor=opt_actor, opt_alpha=opt_alpha, opt_goal=opt_goal,
                              updates=state.updates + 1)
        return state, metrics

    def one(state: TrainState, _):
        key, k_collect, k_sgd = jax.random.split(state.key, 3)
        state, stats = collect(state.replace(key=key), k_collect)
        state = state.replace(env_steps=state.env_steps + config.env_steps_per_update)
        state, metrics = sgd_step(state, k_sgd)
        return state, (metrics, stats)

    def summarise(metrics: dict, stats: dict, state: TrainState) -> dict:
        """A chunk's metrics from its per-update ``metrics`` / ``stats`` (stacked on axis 0): means of the SGD
        metrics, sums of the episode counts, and the counters."""
        out = {k: jnp.mean(v) for k, v in metrics.items()}
        out |= {k: jnp.sum(v) for k, v in stats.items()}
        return out | {"updates": state.updates, "env_steps": state.env_steps}

    def update(state: TrainState) -> tuple[TrainState, dict]:
        state, (metrics, stats) = jax.lax.scan(one, state, None, length=config.updates_per_chunk)
        return state, summarise(metrics, stats, state)

    if not scan_chunk(config, spec):
        # Convolutions inside lax.scan run ~30x slower on XLA's CPU backend (jax 0.10.2, DESIGN.md): for image
        # observations the chunk is a Python loop over one jitted, donated step instead (same keys, same result).
        if dp.mesh is not None:
            raise ValueError("scan_updates=False (image observations) runs on one device; pass scan_updates=True "
                             "to shard it")
        step_jit = jax.jit(lambda state: one(state, None), donate_argnums=0)
        summarise_rows = jax.jit(lambda rows, state: summarise(*jax.tree.map(lambda *x: jnp.stack(x), *rows), state))

        def update_loop(state: TrainState) -> tuple[TrainState, dict]:
            rows = []  # (metrics, stats) of each update
            for _ in range(config.updates_per_chunk):
                state, row = step_jit(state)
                rows.append(row)
            return state, summarise_rows(rows, state)

        return jax.jit(init), update_loop
    # init is jitted so that no two leaves share a buffer (the env's reset aliases obs and final_obs), which
    # donation would refuse.
    if dp.mesh is None:
        return jax.jit(init), jax.jit(update, donate_argnums=0)
    # Sharded: the state keeps one placement in and out. init's reset is plain GSPMD: its Warp calls (once per
    # run) get the whole batch on every device, which then keeps its own envs.
    placed = state_shardings(dp.mesh, jax.eval_shape(init, jax.random.key(0)))
    metrics = jax.sharding.NamedSharding(dp.mesh, jax.sharding.PartitionSpec())  # replicated scalars
    return (jax.jit(init, out_shardings=placed),
            jax.jit(update, donate_argnums=0, in_shardings=(placed,), out_shardings=(placed, metrics)))


def scan_chunk(config: CRLConfig, spec) -> bool:
    """Whether ``update`` scans its chunk in one jit (``config.scan_updates``; by default all but image
    observations, whose convolutions are slow inside ``lax.scan`` on the CPU)."""
    if config.scan_updates is not None:
        return config.scan_updates
    return len(spec.obs_shape) != 3 or jax.default_backend() != "cpu"


def state_shardings(mesh: jax.sharding.Mesh, like: TrainState) -> TrainState:
    """A ``NamedSharding`` per leaf of a train state (arrays or ``ShapeDtypeStruct``): env state and episode ids
    split along axis 0, the buffer's ``[C, E, ...]`` arrays along axis 1 (envs), everything else replicated."""
    return shd.replicated(mesh, like).replace(
        env_state=shd.split(mesh, like.env_state),
        episode_id=shd.split(mesh, like.episode_id),
        buffer=shd.split(mesh, like.buffer, axis=1),
    )


def make_evaluate(config: CRLConfig, goal_space: GoalSpace | None = None, num_episodes: int = 256):
    """A jitted ``evaluate(params, goal_params, key) -> f32[]``: goal success on ``num_episodes`` fresh episodes.

    Each env plays one episode of the original goal-reaching task (start and goal drawn by the env) with the
    policy conditioned on the env's ``goal``; success is reaching the goal before truncation.
    """
    _, nets, goals = make_agent(config, goal_space)
    env = make_env(config, num_episodes, evaluation=True)
    horizon = env.spec.episode_length

    def evaluate(params: CRLParams, goal_params, key: jax.Array) -> jax.Array:
        k_reset, k_act = jax.random.split(key)

        def step(carry, key):
            env_state, finished, success = carry
            goal = goals.single(goal_params, env_state.goal)
            action, _ = policy_action(nets, params, env_state.obs, goal, key, config.eval_deterministic)
            nxt = env.step(env_state, action)
            success = success | (~finished & (nxt.reward > 0))  # reached (FetchPush never terminates)
            finished = finished | nxt.terminated | nxt.truncated
            return (nxt, finished, success), ()

        init = (env.reset(k_reset), jnp.zeros(num_episodes, bool), jnp.zeros(num_episodes, bool))
        keys = jax.random.split(k_act, horizon)
        (_, _, success), _ = jax.lax.scan(step, init, keys)
        return jnp.mean(success.astype(jnp.float32))

    return jax.jit(evaluate)


def random_success(config: CRLConfig, num_episodes: int = 1024, seed: int = 0) -> float:
    """Goal success of the uniform random policy on the configured env (the floor a learner must beat)."""
    env = make_env(config, num_episodes, evaluation=True)

    def run(key):
        def step(carry, key):
            env_state, finished, success = carry
            nxt = env.step(env_state, env.spec.actions.sample(key, num_episodes))
            success = success | (~finished & (nxt.reward > 0))  # reached (FetchPush never terminates)
            return (nxt, finished | nxt.terminated | nxt.truncated, success), ()

        k_reset, k_act = jax.random.split(key)
        init = (env.reset(k_reset), jnp.zeros(num_episodes, bool), jnp.zeros(num_episodes, bool))
        (_, _, success), _ = jax.lax.scan(step, init, jax.random.split(k_act, env.spec.episode_length))
        return jnp.mean(success.astype(jnp.float32))

    return float(jax.jit(run)(jax.random.key(seed)))
