"""Adaptation to novel rewards (paper 3.2, A.4): a pretrained agent refines a goal for a reward it never saw.

For each reward of the env's Table-1 library: the agent collects experience in rounds of fixed-length episodes
(default 50 steps, 20,000 env steps in all) under its policy conditioned on the current best goal; after each
round the goal is re-encoded from all ``(reward, goal)`` tuples seen so far (``learn.goals.encode_reward``, in
the agent's goal space, or in observation space for an observational agent). Then it is evaluated on 100 episodes
of 50 steps from random starts with the final goal, scored by the paper's criteria (``eval/criteria.py``). Before
any reward is seen the agent pursues the goal of a random observation (drawn anew each round).

Equal budgets: with ``method="optimise"`` every goal space re-encodes with the same generator, for
``generator_steps`` per round, warm-started from the previous round's generator; ``method="join"`` uses the
space's join instead (exact for the lattice), so that the gain of the join shows against the same generator.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.checks import check_bool, check_choice, check_positive_int, set_field
from envs.rollout import rollout
from eval.criteria import episode_criteria
from learn.crl.agent import Agent
from learn.goals import RewardEncodingConfig, encode_reward
from learn.goals.diagnostics import jitted_method


@dataclasses.dataclass(frozen=True)
class NovelRewardConfig:
    """Budgets of the adaptation and the evaluation."""

    budget: int = 20_000
    """Env steps of experience per reward."""
    episode_length: int = 50
    num_envs: int = 40
    """Envs collecting in parallel: a round is ``num_envs * episode_length`` env steps."""
    eval_episodes: int = 100
    generator_steps: int = 1000
    """Generator steps per round (``method="optimise"``), each round continuing from the previous round's generator
    (10 rounds at the defaults: 10,000 steps in all, more than the 5,000 a one-shot encoding gets)."""
    negative_feedback: bool = True
    """The generator's negative-feedback term (the paper drops it for FetchPush's observational goals, A.3)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.name != "negative_feedback":
                set_field(self, f.name, check_positive_int(f.name, getattr(self, f.name)))
        set_field(self, "negative_feedback", check_bool("negative_feedback", self.negative_feedback))
        if self.budget < self.num_envs * self.episode_length:
            raise ValueError("budget must cover at least one round of num_envs * episode_length steps")


def episode_env(env_config, num_envs: int, episode_length: int):
    """The env of novel-reward episodes: one step longer than the rollout and no termination at the goal, so no
    auto-reset happens within an episode and the state after each step is the one the step reached."""
    return envs.make(env_config, num_envs=num_envs, episode_length=episode_length + 1, terminate_at_goal=False)


@functools.lru_cache(maxsize=16)
def episode_runner(env_config, num_envs: int, episode_length: int, space, rewards: tuple | None = None):
    """``(env, run)``: :func:`episode_env` and its jitted :func:`make_episodes`, cached so that every agent of one
    env and goal space (the lattice's join and generator entries, every pretraining seed) shares one compile.
    ``rewards``: the rewards recorded (``NovelReward`` entries; default the env's library)."""
    env = episode_env(env_config, num_envs, episode_length)
    return env, make_episodes(env, space, episode_length, rewards)


def make_episodes(env, space, episode_length: int, rewards=None):
    """A jitted ``(agent, space_params, goal f32[G], key) -> (goals f32[T, B, G], rewards f32[T, B, K])``: one
    episode of ``episode_length`` steps per env from random starts, ``agent`` conditioned on ``goal`` (a goal of
    ``space``); ``goals`` are the reached observations' goals in ``space`` and ``rewards`` every reward of
    ``rewards`` (default the library, in ``env.rewards`` order) at each reached state."""
    rewards = list(env.rewards.values() if rewards is None else rewards)

    def run(agent: Agent, space_params, goal, key):
        policy = agent.policy(agent.goals.from_space(goal, env.spec.obs_shape))

        def record(state, action, nxt):
            return space.encode_single(space_params, nxt.obs), jnp.stack([r(nxt) for r in rewards], axis=-1)

        _, (goals, rew) = rollout(env, policy, key, episode_length, record=record)
        return goals, rew

    return jax.jit(run)


@functools.partial(jax.jit, donate_argnums=0)
def _store_rows(buffer: jax.Array, goals: jax.Array, row) -> jax.Array:
    """``buffer f32[N, G]`` with one round's ``goals f32[T, B, G]`` written (time-major, as they were recorded) from
    row ``row`` on, in place (the buffer is donated)."""
    return jax.lax.dynamic_update_slice(buffer, goals.reshape(-1, goals.shape[-1]).astype(buffer.dtype), (row, 0))


def adapt_each(agent: Agent, env_config, reward_names, key, config: NovelRewardConfig = NovelRewardConfig(),
               method: str = "optimise"):  # fmt: skip
    """Run the adaptation for each reward in ``reward_names``, yielding ``(reward, criteria per episode)`` as each
    finishes (``dict(adapt_each(...))`` for all at once). A reward's result depends only on ``key`` and the reward's
    index in the env, not on which others run with it, so a caller may keep each as it comes and later run only
    the rest.

    ``agent``: the pretrained agent (``learn.crl.Trainer(config, goal_space).agent(state)``); rewards are encoded in
    its goal space, or in observation space with the cosine baseline's generator for an observational agent;
    ``method``: ``optimise`` (the generator) or ``join`` (the space's join).
    """
    check_choice("method", method, ("optimise", "join"))
    obs_shape = envs.make(env_config).spec.obs_shape
    space, space_params = agent.goals.reward_space(obs_shape, agent.goal_params)
    env, episodes = episode_runner(env_config, config.num_envs, config.episode_length, space)
    _, evaluation = episode_runner(env_config, config.eval_episodes, config.episode_length, space)
    enc_config = RewardEncodingConfig(method=method, steps=config.generator_steps,
                                      negative_feedback=config.negative_feedback)  # fmt: skip
    # The goal space's parameters go in as arguments, never as closed-over constants (docs/architecture.md).
    encode = jax.jit(lambda p, goals, r, valid, k, init: encode_reward(space, p, goals, r, k, enc_config,
                                                                       init=init, valid=valid))  # fmt: skip
    encode_single = jitted_method(space, "encode_single")  # compiled once per space

    def encoder(goals, r, valid, k, init):
        return encode(space_params, goals, r, valid, k, init)

    def to_goals(obs):
        return encode_single(space_params, obs)

    all_names = list(env.rewards)
    per_round = config.num_envs * config.episode_length
    rounds = config.budget // per_round
    for name in reward_names:
        index = all_names.index(name)
        k = jax.random.fold_in(key, index)
        # All of a reward's data in one preallocated buffer (one shape: the encoder compiles once), kept on the
        # device and written in place: a host copy uploaded every round cost about a second per round for
        # observational goals on images (20,000 x 12,288 floats).
        goals_seen = jnp.zeros((rounds * per_round, space.goal_dim), jnp.float32)  # f32[N, G]
        rewards_seen = np.zeros(rounds * per_round, np.float32)
        goal, generator = None, None
        for i in range(rounds):
            k_round, k_rand, k_enc = jax.random.split(jax.random.fold_in(k, i), 3)
            if goal is None:  # no reward seen yet: explore towards a random observation's goal
                goal = to_goals(env.sample_states(k_rand, 1).obs)[0]
            goals, rew = episodes(agent, space_params, goal, k_round)
            goals_seen = _store_rows(goals_seen, goals, i * per_round)
            rewards_seen[i * per_round : (i + 1) * per_round] = np.asarray(rew[..., index]).reshape(-1)
            if rewards_seen.max() > 0:
                valid = jnp.arange(rounds * per_round) < (i + 1) * per_round
                goal, info = encoder(goals_seen, jnp.asarray(rewards_seen), valid, k_enc, generator)
                generator = info.get("generator")
            else:
                goal = None
        if goal is None:
            goal = to_goals(env.sample_states(jax.random.fold_in(k, 99_999), 1).obs)[0]
        _, rew = evaluation(agent, space_params, goal, jax.random.fold_in(k, 10_000))
        yield name, episode_criteria(np.asarray(rew[..., index]).T)  # [E, T]
