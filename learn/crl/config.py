"""Typed, frozen configuration of contrastive RL (one dataclass per component; checks in ``__post_init__``).

``CRLConfig`` is what ``make_train`` takes; the CLI (``learn/crl/run.py``) is ``tyro`` over it. ``preset(env,
name)`` gives the named configs of an env (``PRESET_NAMES``), sized by what the env is (image or vector
observations, discrete or continuous actions, its episode length), never by its name.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Literal

import tyro

import envs
from envs.checks import check_choice as _choice
from envs.checks import check_positive as _positive
from envs.checks import check_positive_int as _positive_int
from learn.goals.labels import LABELS, Labels

GoalMode = Literal["observational", "latent_single", "latent_sequence", "latent_abstract"]
"""Which goals the agent is conditioned on and relabels with.

``observational``: raw observations (the env's ``goal``; future single observations in hindsight), no goal
space. ``latent_single``: the goal space's encoding of one observation (a length-1 sequence).
``latent_sequence``: as ``latent_single``, and a fraction of the relabeled goals are encodings of future
sequences of random length from the same episode. ``latent_abstract``: a fraction ``abstract_fraction`` of the
relabeled goals are the goal space's ``join`` of a set that holds the future state reached and other states
(``abstract_sets``: more future states of the same episode, reached states of other rows of the batch, or both);
in-batch negatives whose reached state satisfies a row's goal are masked out of the InfoNCE
(``mask_satisfied``; ``learn/crl/abstract.py``).
"""
GOAL_MODES = ("observational", "latent_single", "latent_sequence", "latent_abstract")
ABSTRACT_SETS = ("trajectory", "batch", "both", "nearest")


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Critic ``phi(s, a)``, ``psi(g)`` and actor sizes (paper A.3)."""

    repr_dim: int = 32
    """Size of the contrastive representations ``phi(s, a)`` and ``psi(g)``."""
    critic_hidden: tuple[int, ...] = (256, 256)
    actor_hidden: tuple[int, ...] = (256, 256)
    energy: Literal["dot", "l2"] = "l2"
    """Critic logits: ``phi . psi`` (Eysenbach et al. 2022) or ``-|phi - psi|`` (Zheng et al. 2024)."""
    image_features: int = 256
    """Nature-CNN features for image observations."""
    layer_norm: bool = False
    """A LayerNorm before every hidden ReLU of ``phi``, ``psi`` and the actor (as JaxGCRL's ``use_ln``)."""
    latent_goal_norm: bool = True
    """Standardise latent goals per dimension by running statistics of the training batches before ``psi`` and
    the actor (a goal space's latents are large and offset: unnormalised, the agent barely learns from them)."""
    goal_stats_rate: float = 0.01
    """EMA rate of those statistics (an exact running mean over the first ``1 / rate`` batches)."""
    state_latent: bool = False
    """Latent goals: ``phi(s, a)`` and the actor also see the goal space's latent of the agent's own observation
    ``s`` (standardised as the goals are), so that the critic compares a state and a goal in one space, as
    observational goals do (a function of what the agent observes, nothing more). Without it, the lattice agent
    reached far GridWorld goals much less often than the observational one. Every preset turns it on; the
    field's default keeps the behaviour of runs recorded before it existed (the paper's A.3 networks)."""
    abstract_head: bool = False
    """``latent_abstract`` with ``abstract_extra``: ``phi`` and ``psi`` end in a second ``repr_dim`` embedding that
    the abstract goals' critic uses (their hidden layers shared), so concrete and abstract goals each get a metric
    of their own. With one L2 embedding, every member of a set goal must lie near the set's ``psi``, which pulls
    far-apart states together for the concrete goals too (the triangle inequality)."""

    def __post_init__(self):
        _positive_int("repr_dim", self.repr_dim)
        if not isinstance(self.abstract_head, bool):
            raise ValueError(f"abstract_head must be a bool, got {self.abstract_head!r}")
        for what, widths in (("critic_hidden", self.critic_hidden), ("actor_hidden", self.actor_hidden)):
            if not widths or any(not isinstance(w, int) or w < 1 for w in widths):
                raise ValueError(f"{what} must be a non-empty tuple of positive ints, got {widths!r}")
        _choice("energy", self.energy, ("dot", "l2"))
        _positive_int("image_features", self.image_features)
        if not 0.0 < self.goal_stats_rate <= 1.0:
            raise ValueError(f"goal_stats_rate must be in (0, 1], got {self.goal_stats_rate!r}")


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Critic, actor and entropy objectives."""

    discount: float = 0.99
    """Relabeled goals are ``k >= 1`` steps ahead with probability ``~ discount^(k-1)`` (truncated to the episode)."""
    contrastive: Literal["fwd", "bwd", "sym"] = "fwd"
    """InfoNCE direction: softmax over goals per (s, a) (``fwd``), over (s, a) per goal (``bwd``; its free
    per-goal constant cancels in the actor's argmax over actions), or the mean of both (``sym``)."""
    logsumexp_penalty: float = 0.1
    """Weight of ``mean(logsumexp(logits, axis=1)^2)`` in the InfoNCE critic loss."""
    free_bits: float = 1.0
    """Discrete actions: the KL(pi || uniform) is only penalised above this many nats."""
    kl_coef: float = 1.0
    """Discrete actions: weight of ``max(KL, free_bits)`` in the actor loss."""
    actor_random_goals: float = 0.5
    """Fraction of the actor's batch conditioned on another row's goal instead of its own future one (as in
    Eysenbach et al.'s ``random_goals``): it trains the actor on the far (s, g) pairs that evaluation asks for."""
    target_entropy: float = 0.0
    """Continuous actions: SAC adaptive entropy target."""
    init_log_alpha: float = 0.0
    """Continuous actions: initial log entropy temperature."""

    def __post_init__(self):
        if not 0.0 < self.discount < 1.0:
            raise ValueError(f"discount must be in (0, 1), got {self.discount!r}")
        _choice("contrastive", self.contrastive, ("fwd", "bwd", "sym"))
        if not 0.0 <= self.actor_random_goals <= 1.0:
            raise ValueError(f"actor_random_goals must be in [0, 1], got {self.actor_random_goals!r}")
        if self.logsumexp_penalty < 0 or self.kl_coef < 0 or self.free_bits < 0:
            raise ValueError("logsumexp_penalty, kl_coef and free_bits must be >= 0")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Adam learning rates (one optimiser per parameter group) and gradient clipping."""

    critic_lr: float = 3e-3
    actor_lr: float = 3e-3
    alpha_lr: float = 3e-4
    goal_lr: float = 3e-4
    max_grad_norm: float = 10.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            _positive(f.name, getattr(self, f.name))


@dataclasses.dataclass(frozen=True)
class CRLConfig:
    """Everything ``make_train`` needs: env, sizes, relabeling mode, objectives and optimisers."""

    env: Annotated[envs.EnvConfig, tyro.conf.AvoidSubcommands] = dataclasses.field(
        default_factory=lambda: envs.make_config(envs.DEFAULT_ENV))
    """The env's config (its class names the env; the CLI's ``--env NAME`` picks it, ``--env.FIELD`` sets it)."""
    num_envs: int = 16
    """Batched envs collecting experience."""
    steps_per_update: int = 16
    """Steps of every env collected before each SGD step (``steps_per_update * num_envs`` transitions; paper
    A.4: 16)."""
    updates_per_chunk: int = 100
    """SGD steps in one call of the jitted ``update`` (its ``lax.scan`` length)."""
    loop_updates: bool | None = None
    """Loop over one jitted step in Python (``True``) rather than scan the chunk inside one jit (``False``, ``None``:
    ``learn/loops.py``)."""
    batch_size: int = 256
    """Transitions per SGD step; the critic's logits are ``batch_size x batch_size``."""
    buffer_capacity: int = 4096
    """Time steps kept per env (the buffer holds ``buffer_capacity * num_envs`` transitions)."""
    goals: GoalMode = "observational"
    max_seq_len: int = 8
    """``latent_sequence``: relabeled sequences have a length drawn uniformly from 1..max_seq_len."""
    seq_fraction: float = 0.5
    """``latent_sequence``: fraction of each batch relabeled with a sequence (the rest: single observations)."""
    abstract_fraction: float = 0.5
    """``latent_abstract``: fraction of each batch relabeled with an abstract goal (a join; the rest: the single
    future observation)."""
    abstract_sets: Literal["trajectory", "batch", "both", "nearest"] = "both"
    """``latent_abstract``: what an abstract goal's set holds besides the future state reached: the next future
    states of the same episode (``trajectory``: a sequence of length uniform in 1..max_seq_len), the reached
    states of 1..abstract_others random other rows of the batch (``batch``: other episodes, anywhere), both, or
    the next future states and the reached states of the 1..abstract_others rows nearest in the goal space
    (``nearest``: a compact region)."""
    abstract_others: int = 3
    """``latent_abstract`` with ``batch``, ``both`` or ``nearest`` sets: at most this many other rows' reached
    states join a set (uniform in 1..abstract_others)."""
    abstract_extra: bool = False
    """``latent_abstract``: relabel every row twice instead of making a fraction of the rows abstract in place of
    concrete: once with ``latent_sequence``'s concrete goal (a ``seq_fraction`` of the rows the join of the next
    future states, the rest the state reached) and once with an abstract goal (``abstract_fraction`` of the
    rows; the rest the state reached). The critic's and the actor's losses are the sums of the two relabelings'
    losses over the same transitions, so the concrete goals get all of ``latent_sequence``'s data; the goal and
    actor work per update doubles."""
    mask_satisfied: bool = True
    """``latent_abstract``: leave out of the InfoNCE denominators every in-batch negative ``(i, j)`` whose reached
    state satisfies goal ``j`` (``E(g_reached_i, g_j) >= satisfied_energy``): it is a positive, not a negative."""
    satisfied_energy: float = 0.99
    """Energy at or above which a reached state counts as satisfying a goal (the lattice: exactly 1 for every
    state of the joined set)."""
    train_goal_space: bool = True
    """Goal-space modes: train the goal space jointly in every update (paper A.4), else keep it fixed (e.g. as
    pretrained on diverse data), so the goals the agent is conditioned on do not move."""
    labels: Labels = "content"
    """Joint goal-space training: where the identities of the buffer's observations come from
    (``learn/goals/labels.py``: ``content``, ``temporal`` or ``state``, the simulator's ids, an ablation)."""
    goal_batch_size: int = 256
    """Trajectories per goal-space SGD step (paper A.3: 256)."""
    goal_traj_len: int = 32
    """Length of those trajectories (padded by repeating the episode's last observation, never crossing it)."""
    explore_epsilon: float = 0.1
    """Collection only: probability of a uniformly random action instead of the policy's (per env and step)."""
    eval_episode_length: int = 0
    """Episode length of evaluation (the original goal-reaching task); 0: the env config's. Training may collect
    with longer episodes (``--env.episode-length``), or without goal termination (``--env.terminate-at-goal
    False``), for longer-range hindsight goals: evaluation keeps the task's termination (``eval_env``)."""
    eval_deterministic: bool = False
    """Evaluate the mode of the policy (else, the default: sample it; sampling escapes loops)."""
    # The components' fields are flags of their own names; the env configs keep their prefix (``--maze.size``).
    network: Annotated[NetworkConfig, tyro.conf.OmitArgPrefixes] = NetworkConfig()
    loss: Annotated[LossConfig, tyro.conf.OmitArgPrefixes] = LossConfig()
    optim: Annotated[OptimConfig, tyro.conf.OmitArgPrefixes] = OptimConfig()
    seed: int = 0

    def __post_init__(self):
        if not isinstance(self.env, tuple(envs.CONFIGS.values())):
            raise ValueError(f"env must be an env config ({', '.join(envs.CONFIGS)}), got {self.env!r}")
        _choice("goals", self.goals, GOAL_MODES)
        _choice("labels", self.labels, LABELS)
        if self.labels == "state" and not envs.ENVS[self.env_name].has_observation_ids:
            raise ValueError(f'labels="state" needs the env\'s observation ids, and {self.env_name} has none')
        for name in ("num_envs", "steps_per_update", "updates_per_chunk", "batch_size", "buffer_capacity",
                     "max_seq_len", "goal_batch_size", "goal_traj_len"):
            _positive_int(name, getattr(self, name))
        if self.buffer_capacity % self.steps_per_update:
            raise ValueError(
                f"buffer_capacity ({self.buffer_capacity}) must be a multiple of steps_per_update "
                f"({self.steps_per_update})"
            )
        if self.buffer_capacity < 2 * self.episode_length + self.steps_per_update:
            raise ValueError(
                f"buffer_capacity ({self.buffer_capacity}) must be >= 2 * episode_length + steps_per_update "
                f"({2 * self.episode_length + self.steps_per_update}) so that an episode never meets itself "
                "across the ring"
            )
        if not isinstance(self.eval_episode_length, int) or self.eval_episode_length < 0:
            raise ValueError(f"eval_episode_length must be an int >= 0, got {self.eval_episode_length!r}")
        if not 0.0 <= self.explore_epsilon <= 1.0:
            raise ValueError(f"explore_epsilon must be in [0, 1], got {self.explore_epsilon!r}")
        if not 0.0 <= self.seq_fraction <= 1.0:
            raise ValueError(f"seq_fraction must be in [0, 1], got {self.seq_fraction!r}")
        if not 0.0 <= self.abstract_fraction <= 1.0:
            raise ValueError(f"abstract_fraction must be in [0, 1], got {self.abstract_fraction!r}")
        _choice("abstract_sets", self.abstract_sets, ABSTRACT_SETS)
        _positive_int("abstract_others", self.abstract_others)
        if not isinstance(self.abstract_extra, bool):
            raise ValueError(f"abstract_extra must be a bool, got {self.abstract_extra!r}")
        if self.abstract_extra and self.goals != "latent_abstract":
            raise ValueError(f'abstract_extra relabels with abstract goals: it needs goals="latent_abstract", '
                             f"got {self.goals!r}")
        if self.network.abstract_head and not self.abstract_extra:
            raise ValueError("abstract_head is the critic of abstract_extra's second relabeling: it needs "
                             "abstract_extra")
        if not isinstance(self.mask_satisfied, bool):
            raise ValueError(f"mask_satisfied must be a bool, got {self.mask_satisfied!r}")
        if not 0.0 < self.satisfied_energy <= 1.0:
            raise ValueError(f"satisfied_energy must be in (0, 1], got {self.satisfied_energy!r}")

    @property
    def env_name(self) -> str:
        """The env's name (``gridworld``, ``maze``, ``fetchpush``)."""
        return type(self.env).name

    @property
    def episode_length(self) -> int:
        """Maximum episode length of the configured env."""
        return self.env.episode_length

    @property
    def eval_env(self) -> envs.EnvConfig:
        """The env config of evaluation: the original goal-reaching task, i.e. the env's own goal termination
        (whatever ``env.terminate_at_goal`` collection uses) and ``eval_episode_length`` if set."""
        task = type(self.env)().terminate_at_goal
        length = self.eval_episode_length or self.env.episode_length
        return dataclasses.replace(self.env, episode_length=length, terminate_at_goal=task)

    @property
    def env_steps_per_update(self) -> int:
        """Env transitions collected per SGD step (``steps_per_update * num_envs``)."""
        return self.steps_per_update * self.num_envs


_TINY_NETS = NetworkConfig(critic_hidden=(64, 64), actor_hidden=(64, 64), image_features=64)
_SLOW_LR = OptimConfig(critic_lr=3e-4, actor_lr=3e-4)

PRESET_NAMES = ("cpu-small", "tiny", "paper", "gpu")
"""``cpu-small`` (the default: fits a 2-core CPU; the demo's), ``tiny`` (tests), ``paper`` (A.3-A.4 sizes) and
``gpu`` (thousands of batched envs). Their run budgets are in ``PRESET_BUDGETS``."""

CPU_SMALL_TUNED: dict[str, dict[str, object]] = {
    "gridworld": {"network.layer_norm": True, "explore_epsilon": 0.7},
}
"""Per env, the fields its ``cpu-small`` agents take other than the config's defaults (``network.`` names a
``NetworkConfig`` field), each measured there. GridWorld: a LayerNorm before every hidden ReLU and a random action
in 70% of the collection steps lifted goal success at 1.28M env steps (three seeds; ``docs/history.md``,
"GridWorld's default agents") and within 300 s, where 0.7 held 0.95 on three seeds and 0.5 did not ("The 300 s
search" there). On the other envs and presets they are unmeasured, and not changed."""


def _tuned(config: CRLConfig, env_name: str) -> CRLConfig:
    """``config`` with ``CPU_SMALL_TUNED[env_name]``'s fields set."""
    for name, value in CPU_SMALL_TUNED.get(env_name, {}).items():
        if name.startswith("network."):
            network = dataclasses.replace(config.network, **{name.removeprefix("network."): value})
            config = dataclasses.replace(config, network=network)
        else:
            config = dataclasses.replace(config, **{name: value})
    return config


PRESET_BUDGETS: dict[str, dict[str, float]] = {
    "cpu-small": {"total_env_steps": 20_000_000, "max_wall_s": 600.0},
    "tiny": {"total_env_steps": 20_000, "max_wall_s": 60.0},
    "paper": {"total_env_steps": 1_000_000, "max_wall_s": 0.0},
    "gpu": {"total_env_steps": 50_000_000, "max_wall_s": 0.0},
}
"""Run length per preset name (``TrainArgs.total_env_steps`` / ``max_wall_s``; 0 s: no wall-clock limit)."""


def preset(env_name: str, name: str = "cpu-small") -> CRLConfig:
    """The config ``name`` (``PRESET_NAMES``) for env ``env_name`` (:func:`_sized`), with the networks' state latent
    on (``NetworkConfig.state_latent``)."""
    config = _sized(env_name, name)
    return dataclasses.replace(config, network=dataclasses.replace(config.network, state_latent=True))


def _sized(env_name: str, name: str) -> CRLConfig:
    """The config ``name`` (``PRESET_NAMES``) for env ``env_name``, sized by what the env is:

    - ``cpu-small``: vector observations collect 4 steps per env per update (learning on this CPU is bound by SGD
      steps: success per update is the same with 16, and 4 leaves more of the 2 cores to them, 16k updates in
      240 s instead of 12k); image observations: 16 envs, batch 128 and one shared CNN, 4 steps per update, a
      ring of 512 (episodes over 64 steps) or 256 rows, and Adam at 3e-4 (the paper's presets' rate). At the 3e-3
      that vector observations learn fast with, the critic of the maze's and FetchPush's agents fell within the
      first 100 updates to one constant logit, its InfoNCE ``log B``, and stayed there. With 3e-4 and 16 steps
      per update (the maze's until then) the maze's agent reached goal success 0.066 at 500,000 env steps, with 4
      it reached 0.246 (random actions: 0.028; ``docs/history.md``, "The image agents' collapsed critic"); then
      each env's ``CPU_SMALL_TUNED`` fields (GridWorld's);
    - ``tiny``: the env's smallest config (``envs.TINY``) and small nets;
    - ``paper`` (A.3-A.4: 256 envs, batch 2048 or 128 for images) and ``gpu`` (2048 envs).
    """
    _choice("preset", name, PRESET_NAMES)
    env = envs.make_config(env_name)
    image, continuous = env.image_observations, env.continuous_actions
    big_batch = 128 if image else 2048
    if name == "paper":
        return CRLConfig(env=env, num_envs=256, batch_size=big_batch, buffer_capacity=1024 if image else 4096,
                         explore_epsilon=0.0, optim=_SLOW_LR)
    if name == "gpu":
        return CRLConfig(env=env, num_envs=2048, steps_per_update=4, batch_size=big_batch,
                         buffer_capacity=256 if image else 1024, updates_per_chunk=200, explore_epsilon=0.0,
                         optim=_SLOW_LR)
    if name == "cpu-small":
        if not image:
            return _tuned(CRLConfig(env=env, steps_per_update=4), env_name)
        return _tuned(CRLConfig(env=env, num_envs=16, steps_per_update=4, batch_size=128,
                                buffer_capacity=512 if env.episode_length > 64 else 256, updates_per_chunk=20,
                                goal_batch_size=32, goal_traj_len=16, optim=_SLOW_LR), env_name)  # fmt: skip
    tiny = envs.tiny_config(env_name)
    if continuous:
        return CRLConfig(env=tiny, num_envs=8, steps_per_update=4, batch_size=32, buffer_capacity=128,
                         updates_per_chunk=5, goal_batch_size=8, goal_traj_len=8, network=_TINY_NETS, max_seq_len=4)
    if tiny.image_observations:
        return CRLConfig(env=tiny, num_envs=8, batch_size=32, buffer_capacity=64, updates_per_chunk=5,
                         goal_batch_size=8, goal_traj_len=8, network=_TINY_NETS, max_seq_len=4)
    return CRLConfig(env=tiny, num_envs=16, updates_per_chunk=50, batch_size=64, buffer_capacity=512,
                     network=_TINY_NETS, goal_batch_size=16, goal_traj_len=8, explore_epsilon=0.0,
                     eval_deterministic=True, optim=_SLOW_LR)
