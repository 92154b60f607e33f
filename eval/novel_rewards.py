"""Adaptation to novel rewards (paper 3.2, A.4): a pretrained agent refines a goal for a reward it never saw.

For each reward of the env's Table-1 library: the agent collects experience in rounds of fixed-length episodes
(default 50 steps, 20,000 env steps in all) under the policy conditioned on the current best goal; after each
round the goal is re-encoded from all ``(reward, goal)`` tuples seen so far (``learn.energy.encode_reward``).
Then it is evaluated on 100 episodes of 50 steps from random starts with the final goal, scored by the paper's
criteria (``eval/criteria.py``). Before any reward is seen the agent pursues the goal of a random observation
(drawn anew each round).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import envs
from eval.criteria import episode_criteria
from learn.crl.agent import GoalEncoding
from learn.crl.losses import policy_action
from learn.energy import LatticeGoalSpace, RewardEncodingConfig, encode_reward


@dataclasses.dataclass(frozen=True)
class NovelRewardConfig:
    """Budgets of the adaptation and the evaluation."""

    budget: int = 20_000
    """Env steps of experience per reward."""
    episode_length: int = 50
    num_envs: int = 40
    """Envs collecting in parallel: a round is ``num_envs * episode_length`` env steps."""
    eval_episodes: int = 100
    refine_steps: int = 1000
    """Generator steps per re-encoding (``optimise``; the lattice uses its exact join)."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if not isinstance(getattr(self, f.name), int) or getattr(self, f.name) < 1:
                raise ValueError(f"{f.name} must be a positive int, got {getattr(self, f.name)!r}")
        if self.budget < self.num_envs * self.episode_length:
            raise ValueError("budget must cover at least one round of num_envs * episode_length steps")


def make_episodes(env_name: str, env_kwargs: dict, nets, num_envs: int, episode_length: int, deterministic: bool):
    """A jitted ``(agent_params, goal f32[G], key) -> (obs f32[T, B, ...], rewards f32[T, B, K])``: one episode of
    ``episode_length`` steps per env from random starts, the policy conditioned on ``goal``; ``rewards`` holds
    every reward of the library (in ``env.rewards`` order) at each reached state."""
    # One step longer than the rollout and no termination at the goal: no auto-reset happens within it, so the
    # state after each step is the one the step reached (rewards are functions of it).
    kwargs = dict(env_kwargs, episode_length=episode_length + 1, terminate_at_goal=False)
    env = envs.make(env_name, num_envs=num_envs, **kwargs)
    rewards = list(env.rewards.values())

    def run(agent_params, goal, key):
        k_reset, k_act = jax.random.split(key)
        goals = jnp.broadcast_to(goal, (num_envs,) + goal.shape)

        def step(state, key):
            action, _ = policy_action(nets, agent_params, state.obs, goals, key, deterministic)
            nxt = env.step(state, action)
            return nxt, (nxt.obs, jnp.stack([r(nxt) for r in rewards], axis=-1))

        _, (obs, rew) = jax.lax.scan(step, env.reset(k_reset), jax.random.split(k_act, episode_length))
        return obs, rew

    return env, jax.jit(run)


def adapt_and_evaluate(env_name, env_kwargs, nets, agent_params, goal_space, goal_params, reward_names, key,
                       config: NovelRewardConfig = NovelRewardConfig(), deterministic: bool = False) -> dict:
    """Run the adaptation for each reward in ``reward_names`` and return ``{reward: criteria per episode}``.

    ``agent_params``: the pretrained agent's ``CRLParams`` (``nets`` from ``learn.crl.agent.make_agent``).

    ``goal_space=None`` means observational goals (the goal is an observation, encoded with the cosine
    baseline's generator)."""
    from learn.energy import GoalModelConfig, make_goal_space

    encoding = GoalEncoding(goal_space)
    env, episodes = make_episodes(env_name, env_kwargs, nets, config.num_envs, config.episode_length, deterministic)
    _, evaluation = make_episodes(env_name, env_kwargs, nets, config.eval_episodes, config.episode_length,
                                  deterministic)  # fmt: skip
    space = goal_space or make_goal_space(GoalModelConfig(kind="observational"), env.spec.obs_shape)
    method = "join" if isinstance(space, LatticeGoalSpace) else "optimise"
    enc_config = RewardEncodingConfig(method=method, steps=config.refine_steps)
    encoder = jax.jit(lambda goals, r, k: encode_reward(space, goal_params, goals, r, k, enc_config)[0])
    to_goals = jax.jit(lambda obs: encoding.single(goal_params, obs))
    all_names = list(env.rewards)
    rounds = config.budget // (config.num_envs * config.episode_length)
    results = {}
    for name in reward_names:
        index = all_names.index(name)
        k = jax.random.fold_in(key, index)
        goals_seen, rewards_seen = [], []
        goal = None
        for i in range(rounds):
            k_round, k_rand, k_enc = jax.random.split(jax.random.fold_in(k, i), 3)
            if goal is None:  # no reward seen yet: explore towards a random observation's goal
                probe = env.sample_states(k_rand, 1)
                goal = to_goals(probe.obs)[0]
            obs, rew = episodes(agent_params, goal, k_round)
            goals_seen.append(np.asarray(to_goals(obs.reshape((-1,) + obs.shape[2:]))))
            rewards_seen.append(np.asarray(rew[..., index]).reshape(-1))
            r_all = np.concatenate(rewards_seen)
            if r_all.max() > 0:
                goal = encoder(jnp.asarray(np.concatenate(goals_seen)), jnp.asarray(r_all), k_enc)
            else:
                goal = None
        if goal is None:
            goal = to_goals(env.sample_states(jax.random.fold_in(k, 99_999), 1).obs)[0]
        _, rew = evaluation(agent_params, goal, jax.random.fold_in(k, 10_000))
        results[name] = episode_criteria(np.asarray(rew[..., index]).T)  # [E, T]
    return results
