"""``make_train(config, goal_space=None) -> (init, update)``: contrastive RL as one jitted, donated update.

``update(state)`` runs ``updates_per_chunk`` times [collect ``steps_per_update`` env steps over the batched envs
with the policy conditioned on the env's goal -> insert them into the replay buffer -> one SGD step of the
critic, the actor, the temperature and (when there is one) the goal space] (``learn/loops.py`` decides between
one ``lax.scan`` and a Python loop over one jitted step). Goals:

- no goal space (``goals="observational"``): the agent's goals are raw observations, the env's ``goal`` when
  collecting, a future observation of the same episode when relabeling;
- a goal space (``goals="latent_single"`` / ``"latent_sequence"`` / ``"latent_abstract"``): goals are the space's
  encoding of a single observation (the env's ``goal``, or a future observation) or, for a fraction of the
  relabeled goals in ``latent_sequence`` mode, of a future sequence of random length within the episode; in
  ``latent_abstract`` mode, the space's join of a set holding the future state reached and other states, with
  the in-batch negatives that satisfy a row's goal left out of the InfoNCE (``learn/crl/abstract.py``), or with
  ``abstract_extra`` every row relabeled twice, concretely and abstractly, the losses summed. The goal
  space trains jointly in the same update on its own ``loss`` (own Adam), with observation ids from
  ``config.labels`` stored in the buffer; CRL gradients do not flow into it.

:class:`Trainer` holds the static pieces (env, networks, optimisers, sharding) and one method per part of the
update; ``make_train`` wraps its ``init`` and ``update``. Evaluation, on the trainer's networks, is
``learn/crl/evaluate.py``; the command line and the loop around the update, ``learn/crl/run.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

import envs
from envs.rollout import rollout
from learn.crl import abstract as ab
from learn.crl import buffer as rb
from learn.crl import sharding as shd
from learn.crl.agent import Agent, make_static, policy_action
from learn.crl.config import CRLConfig
from learn.crl.losses import actor_loss, alpha_loss, critic_loss
from learn.crl.networks import CRLParams, init_params, unscale_action
from learn.goals.base import GoalSpace
from learn.goals.labels import content_ids
from learn.loops import loop_steps, make_chunk


@struct.dataclass
class TrainState:
    """Everything ``update`` carries (donated): env, buffer, parameters, optimisers, the update counter.

    Env steps are ``updates * config.env_steps_per_update`` (:func:`env_steps`), a Python int: a counter of its own
    would wrap at 2^31 in long runs (the ``gpu`` preset collects 8,192 transitions per update).
    """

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


def env_steps(config: CRLConfig, updates) -> int:
    """Env transitions collected (over all envs) after ``updates`` SGD steps, as a Python int."""
    return int(updates) * config.env_steps_per_update


def traced_env_steps(config: CRLConfig, updates: jax.Array) -> jax.Array:
    """``int32[]`` env steps inside jitted code (goal-space warm-up schedules), saturating instead of wrapping."""
    cap = (2**31 - 1) // config.env_steps_per_update
    return jnp.minimum(updates, cap) * config.env_steps_per_update


def _adam(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(lr))


def check_agent(config: CRLConfig, goal_space: GoalSpace | None) -> None:
    """Refuse a goal mode without a goal space (or the reverse) and sequences longer than an episode."""
    if config.goals == "observational" and goal_space is not None:
        raise ValueError('goals="observational" conditions on raw observations: pass no goal space')
    if config.goals != "observational" and goal_space is None:
        raise ValueError(f"goals={config.goals!r} needs a goal space")
    if config.max_seq_len > config.episode_length:
        raise ValueError(f"max_seq_len ({config.max_seq_len}) must be <= episode_length ({config.episode_length})")


class Trainer:
    """The static pieces of CRL training and one method per part of the update (see the module docstring)."""

    def __init__(self, config: CRLConfig, goal_space: GoalSpace | None = None, goal_params=None,
                 mesh: jax.sharding.Mesh | None = None):  # fmt: skip
        check_agent(config, goal_space)
        self.config, self.goal_space, self.goal_params0 = config, goal_space, goal_params
        self.env = envs.make(config.env, num_envs=config.num_envs)
        self.spec = self.env.spec
        self.nets, self.goals = make_static(config, self.spec.actions, self.spec.obs_shape, goal_space)
        self.discrete = self.spec.actions.discrete
        self.abstract = config.goals == "latent_abstract"
        sequences = self.abstract and (config.abstract_sets != "batch" or config.abstract_extra)
        self.max_seq = config.max_seq_len if config.goals == "latent_sequence" or sequences else 1
        self.seq_fraction = config.seq_fraction if config.goals == "latent_sequence" else float(sequences)
        """``latent_abstract``: every row gets a future sequence; only abstract rows' sets (and, with
        ``abstract_extra``, the ``seq_fraction`` of concrete goals that are sequences) use more than its first
        state (``learn.crl.abstract.abstract_sets``, :meth:`_abstract_goals`)."""
        self.train_goals = goal_space is not None and config.train_goal_space and goal_space.trainable
        self.cache_features = goal_space is not None and not self.train_goals
        """A fixed goal space: each reached observation's features are computed once, at insert, and pooled into
        goals at sampling (instead of encoding every batch's goal sequences again)."""
        opt = config.optim
        self.tx_critic = _adam(opt.critic_lr, opt.max_grad_norm)
        self.tx_actor = _adam(opt.actor_lr, opt.max_grad_norm)
        self.tx_alpha = optax.adam(opt.alpha_lr)
        self.tx_goal = _adam(opt.goal_lr, opt.max_grad_norm)
        self.dp = shd.DataParallel(mesh)
        self.stepper = self.env
        if self.dp.mesh is not None:  # each device steps its own envs (Warp kernels cannot be split by GSPMD)
            shd.check_divisible(self.dp.mesh, num_envs=config.num_envs, batch_size=config.batch_size)
            if self.train_goals:
                shd.check_divisible(self.dp.mesh, goal_batch_size=config.goal_batch_size)
            self.stepper = shd.ShardedEnv(self.env, self.dp.mesh)

    # ------------------------------------------------------------------------------------------------ state
    def init(self, key: jax.Array) -> TrainState:
        """A fresh train state: envs reset, an empty buffer, fresh parameters (the goal space's from
        ``goal_params`` where given)."""
        cfg, spec = self.config, self.spec
        k_env, k_goal, k_params, k_state = jax.random.split(key, 4)
        env_state = self.env.reset(k_env)
        if self.goal_params0 is not None:
            params0 = self.goal_params0
        else:
            params0 = {} if self.goal_space is None else self.goal_space.init(k_goal)
        goal = self.goals.single(params0, env_state.goal)  # f32[E, G]
        params = init_params(self.nets, k_params, env_state.obs, goal, cfg.loss)
        feat_dim = 0
        if self.cache_features:
            feat_dim = jax.eval_shape(self.goal_space.features, params0, env_state.obs[:1]).shape[-1]
        obs_feat_dim = feat_dim if self.nets.state_latent else 0
        buffer = rb.init_buffer(cfg.buffer_capacity, cfg.num_envs, spec.obs_shape, spec.obs_dtype, spec.actions.shape,
                                spec.actions.dtype, feat_dim, obs_feat_dim)  # fmt: skip
        return TrainState(
            env_state=env_state,
            episode_id=jnp.zeros((cfg.num_envs,), jnp.int32),
            buffer=buffer,
            params=params,
            goal_params=params0,
            opt_critic=self.tx_critic.init((params.encoder, params.sa, params.goal)),
            opt_actor=self.tx_actor.init(params.actor),
            opt_alpha=self.tx_alpha.init(params.log_alpha),
            opt_goal=self.tx_goal.init(params0),
            key=k_state,
            updates=jnp.zeros((), jnp.int32),
        )

    # ------------------------------------------------------------------------------------------- collecting
    def explore_policy(self, state: TrainState):
        """The collection policy: the agent conditioned on each env's goal, with probability ``explore_epsilon``
        a uniformly random action instead (per env and step)."""
        cfg, spec = self.config, self.spec

        def act(env_state, key):
            goal = self.goals.single(state.goal_params, env_state.goal)  # f32[E, G]
            latent = self.goals.single(state.goal_params, env_state.obs) if self.nets.state_latent else None
            k_pi, k_eps, k_rand = jax.random.split(key, 3)
            action, _ = policy_action(self.nets, state.params, env_state.obs, goal, k_pi, False, latent)
            if cfg.explore_epsilon > 0:
                explore = jax.random.uniform(k_eps, (cfg.num_envs,)) < cfg.explore_epsilon  # bool[E]
                rand = spec.actions.sample(k_rand, cfg.num_envs)
                action = jnp.where(explore if self.discrete else explore[:, None], rand, action)
            return action

        return act

    def observation_ids(self, nxt) -> jax.Array | None:
        """``int32[E]`` identities of the observations ``nxt.final_obs`` just reached, for labels ``state`` and
        ``content`` (``None`` for ``temporal``, numbered by :meth:`temporal_ids`)."""
        if self.config.labels == "state":
            return self.env.observation_ids(nxt, final=True)
        if self.config.labels == "content":
            return content_ids(nxt.final_obs, len(self.spec.obs_shape))
        return None

    def temporal_ids(self, updates: jax.Array) -> jax.Array:
        """``int32[T, E]``: an identity per transition of this collection, unique among all the ring holds."""
        cfg = self.config
        t = jnp.arange(cfg.steps_per_update, dtype=jnp.int32)[:, None]
        row = (updates * cfg.steps_per_update + t) % (2 * cfg.buffer_capacity)
        return row * cfg.num_envs + jnp.arange(cfg.num_envs, dtype=jnp.int32)[None]

    def collect(self, state: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        """``steps_per_update`` env steps under :meth:`explore_policy`, inserted into the buffer (with observation
        ids when the goal space trains jointly)."""
        cfg = self.config

        keep_obs_feats = self.cache_features and self.nets.state_latent

        def record(env_state, action, nxt):
            stored = action if self.discrete else unscale_action(self.spec.actions, action)
            done = nxt.terminated | nxt.truncated  # bool[E]
            at_goal = done & (nxt.reward > 0)  # an episode ending at its goal (FetchPush never terminates)
            ids = self.observation_ids(nxt) if self.train_goals else None
            # s_t's features in the step that acted on it: where the space's single goal is its features (the
            # lattice), XLA computes them once for acting and for the buffer
            obs_feats = self.goal_space.features(state.goal_params, env_state.obs) if keep_obs_feats else None
            return env_state.obs, stored, nxt.final_obs, done, at_goal, ids, obs_feats

        env_state, (obs, stored, next_obs, done, at_goal, ids, obs_feats) = rollout(
            self.stepper, self.explore_policy(state), key, cfg.steps_per_update, state.env_state, record)
        if self.train_goals and ids is None:
            ids = self.temporal_ids(state.updates)
        # Episode ids: each env's counter grows by one after every step that ended an episode.
        ended = done.astype(jnp.int32)  # int32[T, E]
        episode = state.episode_id[None] + jnp.cumsum(ended, axis=0) - ended
        feats = self.goal_space.features(state.goal_params, next_obs) if self.cache_features else None  # [T, E, F]
        buffer = self.dp.columns(rb.insert(state.buffer, obs, stored, next_obs, episode, ids, feats, obs_feats))
        stats = {"episodes": jnp.sum(done), "successes": jnp.sum(at_goal)}  # episodes ending at their goal
        return state.replace(env_state=env_state, episode_id=episode[-1] + ended[-1], buffer=buffer), stats

    # ---------------------------------------------------------------------------------------------- learning
    def sgd_step(self, state: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        """One SGD step of the critic, the actor, the temperature (continuous actions) and the goal space."""
        cfg = self.config
        k_batch, k_actor, k_goal, k_traj, k_abstract = jax.random.split(key, 5)
        batch = self.dp.rows(rb.sample_batch(state.buffer, k_batch, cfg.batch_size, cfg.episode_length,
                                             cfg.loss.discount, self.max_seq, self.seq_fraction,
                                             features=self.cache_features))  # fmt: skip
        params = state.params
        if self.abstract:
            relabelings, abstract_metrics = self._abstract_goals(state.goal_params, batch, k_abstract)
        elif self.cache_features:
            relabelings = [(self.goal_space.pool(state.goal_params, batch.goal_feat, batch.goal_mask), None)]
        else:
            relabelings = [(self.goals.sequence(state.goal_params, batch.goal_obs, batch.goal_mask), None)]
        relabelings = [(jax.lax.stop_gradient(goal), exclude) for goal, exclude in relabelings]
        goals = [goal for goal, _ in relabelings]
        obs_latent = self._obs_latents(state.goal_params, batch)
        # The statistics first, so that this batch is standardised by them as well; with two relabelings
        # (``abstract_extra``), over both: a join may lie where no single goal does (the paper space's abstract
        # codes), and statistics of the concrete goals alone would scale it by up to 1e3.
        if self.nets.goal_norm:
            every_goal = jnp.concatenate(goals)  # f32[R * B, G]
            params = params.replace(goal_stats=params.goal_stats.update(every_goal, cfg.network.goal_stats_rate))
        # The actor and the temperature see the critic of before this step's critic update.
        critic, opt_critic, metrics = self._critic(params, state.opt_critic, batch, relabelings, obs_latent)
        if self.abstract:
            metrics |= abstract_metrics
        actor, opt_actor, opt_alpha, actor_metrics = self._actor(params, state.opt_actor, state.opt_alpha, batch,
                                                                 goals, k_actor, obs_latent)  # fmt: skip
        params = critic.replace(actor=actor.actor, log_alpha=actor.log_alpha)
        metrics |= actor_metrics
        goal_params, opt_goal = state.goal_params, state.opt_goal
        if self.train_goals:
            goal_params, opt_goal, goal_metrics = self._goal_space(state, k_traj, k_goal)
            metrics |= goal_metrics
        state = state.replace(params=params, goal_params=goal_params, opt_critic=opt_critic, opt_actor=opt_actor,
                              opt_alpha=opt_alpha, opt_goal=opt_goal, updates=state.updates + 1)  # fmt: skip
        return state, metrics

    def _obs_latents(self, goal_params, batch) -> jax.Array | None:
        """``f32[B, G]``: the goal space's latents of the batch's observations (``None`` where the networks do not
        take them: ``NetworkConfig.state_latent``), from the features stored at insert (a fixed space; the acting
        policy encodes each observation itself) or, for a jointly trained space, encoded now."""
        if not self.nets.state_latent:
            return None
        if self.cache_features:
            ones = jnp.ones(batch.obs_feat.shape[:1] + (1,), bool)  # bool[B, 1]: single observations
            latent = self.goal_space.pool(goal_params, batch.obs_feat[:, None], ones)
        else:
            latent = self.goals.single(goal_params, batch.obs)
        return jax.lax.stop_gradient(latent)

    def _abstract_goals(self, goal_params, batch, key):
        """``latent_abstract``: the batch's relabelings, each a goal per row ``f32[B, G]`` and the in-batch pairs to
        leave out of its InfoNCE (``bool[B, B]``, or ``None``), and metrics.

        One relabeling (a join for a fraction of the rows; the pairs whose reached state satisfies the column's
        goal left out, without ``mask_satisfied`` none), or with ``abstract_extra`` two: first the concrete goals of
        ``latent_sequence`` (a ``seq_fraction`` of the rows pool their future sequence, the rest the state reached;
        nothing left out), then the abstract ones."""
        cfg, space = self.config, self.goal_space
        k_abstract, k_concrete = jax.random.split(key) if cfg.abstract_extra else (key, None)
        feats = batch.goal_feat if self.cache_features else space.features(goal_params, batch.goal_obs)  # [B, S, F]
        singles = ab.single_goals(space, goal_params, feats)  # f32[B, S, G]
        goal, abstract = ab.abstract_goals(space, goal_params, singles, batch.goal_mask, k_abstract,
                                           cfg.abstract_fraction, cfg.abstract_sets, cfg.abstract_others)  # fmt: skip
        goal = jax.lax.stop_gradient(goal)
        metrics = {"abstract_fraction": jnp.mean(abstract.astype(jnp.float32))}
        exclude = None
        if cfg.mask_satisfied:
            reached = jax.lax.stop_gradient(singles[:, 0])  # f32[B, G]: each row's future state reached
            exclude = ab.satisfied_negatives(space, goal_params, reached, goal, cfg.satisfied_energy)  # bool[B, B]
        if not cfg.abstract_extra:
            return [(goal, exclude)], metrics
        b, s = batch.goal_mask.shape
        sequence = jax.random.uniform(k_concrete, (b,)) < cfg.seq_fraction  # bool[B]
        first = jnp.arange(s)[None, :] == 0  # bool[1, S]
        concrete_mask = batch.goal_mask & (first | sequence[:, None])  # bool[B, S]
        concrete = space.pool(goal_params, feats, concrete_mask)  # f32[B, G]
        return [(concrete, None), (goal, exclude)], metrics

    def _head(self, relabeling: int) -> int:
        """The critic embedding relabeling ``relabeling`` is scored by: its own with ``abstract_head`` (0: concrete,
        1: abstract), else the one embedding."""
        return relabeling if self.config.network.abstract_head else 0

    def _critic(self, params: CRLParams, opt_state, batch, relabelings, obs_latent=None):
        """One step of the critic on the sum of the InfoNCE losses of ``relabelings`` (``[(goal f32[B, G], exclude
        bool[B, B] | None), ...]``: the batch's transitions with each set of goals; the first's metrics unprefixed,
        a second's as ``abstract/...``)."""

        def loss(critic):
            total, metrics = 0.0, {}
            for i, (goal, exclude) in enumerate(relabelings):
                value, m = critic_loss(self.nets, critic, params, batch.obs, batch.action, goal, self.config.loss,
                                       exclude, obs_latent, self._head(i))  # fmt: skip
                total = total + value
                metrics |= _relabeling_metrics(m, i)
            return total, metrics

        critic = (params.encoder, params.sa, params.goal)
        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(critic)
        updates, opt_state = self.tx_critic.update(grads, opt_state, critic)
        encoder, sa, goal_net = optax.apply_updates(critic, updates)
        return params.replace(encoder=encoder, sa=sa, goal=goal_net), opt_state, {"critic_loss": value, **metrics}

    def _actor(self, params: CRLParams, opt_actor, opt_alpha, batch, goals, key, obs_latent=None):
        """The actor (and, for continuous actions, the temperature), against the critic in ``params``, on the sum of
        its losses over ``goals`` (``[f32[B, *goal], ...]``, one per relabeling; the first's metrics unprefixed).
        A fraction ``actor_random_goals`` of rows sees another row's goal (far goals, as at evaluation)."""
        cfg = self.config
        key, k_mix = jax.random.split(key)
        use_other = jax.random.uniform(k_mix, (cfg.batch_size,)) < cfg.loss.actor_random_goals  # bool[B]
        use_other = use_other.reshape(use_other.shape + (1,) * (goals[0].ndim - 1))
        actor_goals = [jnp.where(use_other, jnp.roll(goal, 1, axis=0), goal) for goal in goals]  # f32[B, *goal]

        def loss(actor):
            total, metrics, log_probs = 0.0, {}, []
            for i, goal in enumerate(actor_goals):
                k_sample = key if i == 0 else jax.random.fold_in(key, i)
                value, m = actor_loss(self.nets, actor, params, batch.obs, goal, k_sample, cfg.loss, obs_latent,
                                      self._head(i))  # fmt: skip
                total = total + value
                log_probs.append(m.pop("log_prob"))
                metrics |= _relabeling_metrics(m, i)
            return total, metrics | {"log_prob": jnp.concatenate(log_probs)}

        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params.actor)
        updates, opt_actor = self.tx_actor.update(grads, opt_actor, params.actor)
        actor = optax.apply_updates(params.actor, updates)
        log_prob = metrics.pop("log_prob")
        metrics = {"actor_loss": value, **metrics}
        log_alpha = params.log_alpha
        if not self.discrete:
            value, grad = jax.value_and_grad(alpha_loss)(params.log_alpha, log_prob, cfg.loss)
            updates, opt_alpha = self.tx_alpha.update(grad, opt_alpha, params.log_alpha)
            log_alpha = optax.apply_updates(params.log_alpha, updates)
            metrics |= {"alpha_loss": value, "alpha": jnp.exp(log_alpha)}
        return params.replace(actor=actor, log_alpha=log_alpha), opt_actor, opt_alpha, metrics

    def _goal_space(self, state: TrainState, k_traj, k_loss):
        """One step of the goal space's own loss on trajectories from the buffer, labelled by their stored ids."""
        cfg = self.config
        traj, traj_ids = self.dp.rows(rb.sample_trajectories(state.buffer, k_traj, cfg.goal_batch_size,
                                                             cfg.goal_traj_len))  # fmt: skip
        step = traced_env_steps(cfg, state.updates)

        def loss(goal_params):
            return self.goal_space.loss(goal_params, traj, traj_ids, k_loss, step)

        (value, metrics), grads = jax.value_and_grad(loss, has_aux=True)(state.goal_params)
        updates, opt_goal = self.tx_goal.update(grads, state.opt_goal, state.goal_params)
        goal_params = optax.apply_updates(state.goal_params, updates)
        return goal_params, opt_goal, {"goal_loss": value, **{f"goal/{k}": v for k, v in metrics.items()}}

    # ----------------------------------------------------------------------------------------------- update
    def one(self, state: TrainState, _=None) -> tuple[TrainState, tuple[dict, dict]]:
        """Collect, then one SGD step; returns the SGD metrics and the collection's episode counts."""
        key, k_collect, k_sgd = jax.random.split(state.key, 3)
        state, stats = self.collect(state.replace(key=key), k_collect)
        state, metrics = self.sgd_step(state, k_sgd)
        return state, (metrics, stats)

    def summarise(self, rows: tuple[dict, dict], state: TrainState) -> dict:
        """A chunk's metrics from its per-update ``(metrics, stats)`` (stacked on axis 0): means of the SGD metrics,
        sums of the episode counts, and the update counter."""
        metrics, stats = rows
        out = {k: jnp.mean(v) for k, v in metrics.items()}
        out |= {k: jnp.sum(v) for k, v in stats.items()}
        return out | {"updates": state.updates}

    def make_update(self) -> Callable[[TrainState], tuple[TrainState, dict]]:
        """The jitted, state-donating ``update(state) -> (state, metrics)`` of ``updates_per_chunk`` steps."""
        cfg = self.config
        loop = loop_steps(cfg.loop_updates)
        if loop and self.dp.mesh is not None:
            raise ValueError("a looped chunk (loop_updates=True) runs on one device; drop loop_updates to shard it")
        summarise = jax.jit(self.summarise)
        if loop:
            chunk = make_chunk(self.one, cfg.updates_per_chunk, True, dict(donate_argnums=0))

            def update_loop(state: TrainState):
                state, rows = chunk(state, None)
                return state, summarise(rows, state)

            return update_loop

        def update(state: TrainState):
            state, rows = jax.lax.scan(self.one, state, None, length=cfg.updates_per_chunk)
            return state, self.summarise(rows, state)

        if self.dp.mesh is None:
            return jax.jit(update, donate_argnums=0)
        placed = self.shardings()
        replicated = jax.sharding.NamedSharding(self.dp.mesh, jax.sharding.PartitionSpec())
        return jax.jit(update, donate_argnums=0, in_shardings=(placed,), out_shardings=(placed, replicated))

    def make_init(self) -> Callable[[jax.Array], TrainState]:
        """The jitted ``init`` (jitted so that no two leaves share a buffer: the env's reset aliases ``obs`` and
        ``final_obs``, which donation would refuse). Sharded: its Warp calls (once per run) get the whole batch on
        every device, which then keeps its own envs."""
        if self.dp.mesh is None:
            return jax.jit(self.init)
        return jax.jit(self.init, out_shardings=self.shardings())

    def shardings(self) -> TrainState:
        """A ``NamedSharding`` per leaf of the train state: env state and episode ids split along axis 0, the
        buffer's ``[C, E, ...]`` arrays along axis 1 (envs), everything else replicated."""
        mesh = self.dp.mesh
        like = jax.eval_shape(self.init, jax.random.key(0))
        return shd.replicated(mesh, like).replace(
            env_state=shd.split(mesh, like.env_state),
            episode_id=shd.split(mesh, like.episode_id),
            buffer=shd.split(mesh, like.buffer, axis=1),
        )

    def agent(self, state: TrainState, deterministic: bool | None = None) -> Agent:
        """The agent of a train state (``deterministic``: act by the policy's mode; default: the config's)."""
        det = self.config.eval_deterministic if deterministic is None else deterministic
        return Agent(state.params, state.goal_params, self.nets, self.goals, det)


def _relabeling_metrics(metrics: dict, relabeling: int) -> dict:
    """A relabeling's loss metrics as logged: the first's (concrete) as they are, a second's as ``abstract/...``."""
    return metrics if relabeling == 0 else {f"abstract/{k}": v for k, v in metrics.items()}


def make_train(config: CRLConfig, goal_space: GoalSpace | None = None, goal_params=None,
               mesh: jax.sharding.Mesh | None = None):  # fmt: skip
    """``init(key) -> TrainState`` and the jitted, state-donating ``update(state) -> (state, metrics)``.

    ``goal_params``: start the goal space from these (e.g. pretrained on diverse data) instead of a fresh init.

    ``mesh``: data-parallel over its ``"data"`` axis (``learn.crl.sharding``: envs, buffer and SGD batch split,
    parameters replicated, env steps under ``shard_map``); ``None`` or one device: the single-device program.

    ``metrics`` are means over the chunk's SGD steps, plus ``episodes`` / ``successes`` (training episodes that
    ended / reached their goal during the chunk) and the counter ``updates``.
    """
    trainer = Trainer(config, goal_space, goal_params, mesh)
    return trainer.make_init(), trainer.make_update()
