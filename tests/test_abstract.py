"""Abstract goals (``goals="latent_abstract"``): the masked InfoNCE against hand-computed values, the sets and
joins, a toy run with the fixed and the jointly trained lattice, and the zero-shot table at toy size."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.core import DiscreteActions
from learn.crl import LossConfig, NetworkConfig, make_train, preset
from learn.crl import abstract as ab
from learn.crl.evaluate import make_abstract_evaluate, make_evaluate
from learn.crl.losses import critic_loss, infonce
from learn.crl.networks import init_params, make_nets
from learn.crl.trainer import Trainer
from learn.goals import LatticeConfig, LatticeGoalSpace, make_goal_config, make_goal_space

TINY = preset("gridworld", "tiny")
TINY_OBS = (32,)  # GridWorld's LiDAR rays
SMALL_LATTICE = LatticeConfig(obs_features=16, hidden=16, lattice_dim=8, batch_size=16)


def hand_infonce(logits: np.ndarray, exclude: np.ndarray, direction: str) -> float:
    """InfoNCE written out in loops: row ``i``'s (fwd) or column ``j``'s (bwd) denominator over the pairs not
    excluded."""
    b = len(logits)
    fwd = [-(logits[i, i] - np.log(sum(np.exp(logits[i, j]) for j in range(b) if i == j or not exclude[i, j])))
           for i in range(b)]  # fmt: skip
    bwd = [-(logits[j, j] - np.log(sum(np.exp(logits[i, j]) for i in range(b) if i == j or not exclude[i, j])))
           for j in range(b)]  # fmt: skip
    return {"fwd": np.mean(fwd), "bwd": np.mean(bwd), "sym": 0.5 * (np.mean(fwd) + np.mean(bwd))}[direction]


@pytest.mark.parametrize("direction", ["fwd", "bwd", "sym"])
def test_infonce_leaves_excluded_pairs_out_of_the_denominators(direction):
    logits = np.asarray(jax.random.normal(jax.random.key(0), (5, 5)), np.float64) * 2.0
    exclude = np.zeros((5, 5), bool)
    exclude[1, 0] = exclude[3, 0] = exclude[2, 4] = True
    exclude[2, 2] = True  # a diagonal entry is never excluded (the row's own positive)
    got, _ = infonce(jnp.asarray(logits, jnp.float32), direction, jnp.asarray(exclude))
    np.testing.assert_allclose(float(got), hand_infonce(logits, exclude, direction), rtol=1e-5)
    plain, _ = infonce(jnp.asarray(logits, jnp.float32), direction)
    np.testing.assert_allclose(float(plain), hand_infonce(logits, np.zeros((5, 5), bool), direction), rtol=1e-5)
    assert float(got) < float(plain)  # fewer negatives in every denominator that lost one


# Reached states' single goals (lattice vectors) chosen by hand: row 0's abstract goal is the join (element-wise
# min) of rows 0 and 1's reached states; rows 1-3 keep their own. Every other pair violates the order by >= 1.
REACHED = np.array([[5.0, 1.0, 1.0], [1.0, 5.0, 1.0], [3.0, 3.0, 0.0], [0.0, 2.0, 6.0]], np.float32)
GOALS = np.concatenate([np.minimum(REACHED[0], REACHED[1])[None], REACHED[1:]])


def test_satisfied_negatives_of_a_hand_made_batch():
    space = make_goal_space(SMALL_LATTICE, (4,))
    exclude = np.asarray(ab.satisfied_negatives(space, {}, jnp.asarray(REACHED), jnp.asarray(GOALS), 0.99))
    expected = np.zeros((4, 4), bool)
    expected[1, 0] = True  # row 1 reached a state of row 0's joined set: E = 1 exactly
    np.testing.assert_array_equal(exclude, expected)
    e = np.asarray(space.energy({}, jnp.asarray(REACHED)[:, None], jnp.asarray(GOALS)[None]))
    assert e[1, 0] == 1.0 and np.all(np.diagonal(e) == 1.0)
    assert np.max(np.where(expected | np.eye(4, dtype=bool), 0.0, e)) < 0.4


def test_critic_loss_with_a_satisfied_negative_matches_hand_infonce():
    """The critic's loss on a constructed batch where row 1's reached state satisfies row 0's abstract goal: the
    InfoNCE leaves that pair out of row 0's denominators, exactly as the hand computation does."""
    loss = LossConfig(contrastive="sym", logsumexp_penalty=0.1)
    nets = make_nets(NetworkConfig(critic_hidden=(16,), actor_hidden=(16,), latent_goal_norm=False, state_latent=False),
                     DiscreteActions(4), obs_rank=1, obs_goals=False)  # fmt: skip
    obs = jax.random.normal(jax.random.key(1), (4, 6))
    action = jnp.array([0, 1, 2, 3], jnp.int32)
    goal = jnp.asarray(GOALS)
    params = init_params(nets, jax.random.key(2), obs, goal, loss)
    space = make_goal_space(SMALL_LATTICE, (4,))
    exclude = ab.satisfied_negatives(space, {}, jnp.asarray(REACHED), goal, 0.99)
    critic = (params.encoder, params.sa, params.goal)
    value, metrics = critic_loss(nets, critic, params, obs, action, goal, loss, exclude)
    plain, _ = critic_loss(nets, critic, params, obs, action, goal, loss)

    phi = np.asarray(nets.sa.apply(params.sa, obs, jax.nn.one_hot(action, 4)), np.float64)  # f64[4, K]
    psi = np.asarray(nets.goal.apply(params.goal, goal), np.float64)
    logits = -np.sqrt(((phi[:, None] - psi[None]) ** 2).sum(-1) + 1e-12)  # the l2 critic
    mask = np.asarray(exclude)
    lse = np.array([np.log(sum(np.exp(logits[i, j]) for j in range(4) if not mask[i, j])) for i in range(4)])
    expected = hand_infonce(logits, mask, "sym") + 0.1 * np.mean(lse**2)
    np.testing.assert_allclose(float(value), expected, rtol=1e-5)
    assert abs(float(value) - float(plain)) > 1e-4  # the mask changes the loss
    np.testing.assert_allclose(float(metrics["excluded_negatives"]), 1 / 12, rtol=1e-6)


@pytest.mark.parametrize("sets", ["trajectory", "batch", "both", "nearest"])
def test_abstract_sets_hold_the_reached_state_and_their_joins_are_satisfied(sets):
    b, s, m, g = 64, 4, 3, 5
    k_goal, k_len, k_sets, k_join = jax.random.split(jax.random.key(3), 4)
    singles = jax.random.uniform(k_goal, (b, s, g), minval=0.0, maxval=3.0)  # f32[B, S, G]
    length = jax.random.randint(k_len, (b,), 1, s + 1)
    seq_mask = jnp.arange(s)[None] < length[:, None]  # bool[B, S]
    space = make_goal_space(SMALL_LATTICE, (4,))
    members, mask, abstract = ab.abstract_sets(k_sets, singles, seq_mask, 0.5, sets, m, space, {})
    members, mask, abstract = np.asarray(members), np.asarray(mask), np.asarray(abstract)
    assert 0.3 < abstract.mean() < 0.7
    assert mask[:, 0].all()  # the reached state is always in the set
    assert (mask.sum(1)[~abstract] == 1).all()  # concrete rows: it alone
    own = mask[:, :s]
    if sets == "batch":
        assert (own.sum(1) == 1).all()
    else:
        np.testing.assert_array_equal(own[abstract], np.asarray(seq_mask)[abstract])
    if sets == "trajectory":
        assert members.shape[1] == s
    else:
        counts = mask[:, s:].sum(1)
        assert members.shape[1] == s + m and set(counts[abstract]) <= set(range(1, m + 1)) and counts.max() == m
    if sets == "nearest":  # the lattice's distance is the squared Euclidean one: the m nearest reached states
        reached = np.asarray(singles[:, 0])
        d = ((reached[:, None] - reached[None]) ** 2).sum(-1) + np.diag(np.full(b, np.inf))
        for i in np.flatnonzero(abstract):
            chosen = {int(np.flatnonzero((reached == v).all(1))[0]) for v in members[i, s:][mask[i, s:]]}
            assert chosen == set(np.argsort(d[i])[: mask[i, s:].sum()].tolist())
    joined = np.asarray(ab.join_rows(space, {}, jnp.asarray(members), jnp.asarray(mask), k_join))
    np.testing.assert_allclose(joined, np.min(np.where(mask[..., None], members, np.inf), axis=1))
    # Every other row whose reached state went into a row's set satisfies that row's goal: it is excluded.
    goals = np.where(abstract[:, None], joined, np.asarray(singles[:, 0]))
    exclude = np.asarray(ab.satisfied_negatives(space, {}, singles[:, 0], jnp.asarray(goals), 0.99))
    reached = np.asarray(singles[:, 0])
    found = 0
    for i in np.flatnonzero(abstract):
        for vec in members[i][mask[i]][1:]:
            for j in np.flatnonzero((reached == vec).all(1)):
                if j != i:
                    assert exclude[j, i]
                    found += 1
    assert (found > 0) == (sets != "trajectory")
    assert not np.diagonal(exclude).any()


# ------------------------------------------------------------------------------------------- a toy run
class ScaledLiDARLattice(LatticeGoalSpace):
    """A fixed lattice that separates observations: each observation's embedding is its LiDAR readings times 10
    (distinct cells differ by at least a 20th of the range on some ray, so ``E`` of two distinct cells' goals is
    well below 1). A freshly initialised lattice does not separate them (every ``E`` is about 1)."""

    def init(self, key):
        return {}

    def features(self, params, obs):
        return 10.0 * obs


@pytest.mark.parametrize("train_goal_space", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_latent_abstract_trains_with_a_fixed_and_a_joint_lattice(train_goal_space):
    """Fixed: the scaled lattice, whose satisfied negatives are the constructed ones and equal cells; joint: a
    fresh small lattice trained along (at first it holds every state under every goal, so most negatives are
    excluded: the critic learns once the lattice separates states)."""
    cfg = dataclasses.replace(TINY, goals="latent_abstract", updates_per_chunk=10, max_seq_len=4,
                              train_goal_space=train_goal_space)  # fmt: skip
    if train_goal_space:
        space = make_goal_space(SMALL_LATTICE, TINY_OBS)
    else:
        space = ScaledLiDARLattice(dataclasses.replace(SMALL_LATTICE, lattice_dim=TINY_OBS[0]), TINY_OBS)
    init, update = make_train(cfg, space)
    state = init(jax.random.key(0))
    before = jax.tree.map(np.asarray, state.goal_params)
    for _ in range(3):
        state, metrics = update(state)
    metrics = {k: float(v) for k, v in metrics.items()}
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    assert 0.3 < metrics["abstract_fraction"] < 0.7
    # Each abstract row with other rows' reached states in its set excludes them (the lattice: exactly).
    if train_goal_space:
        assert 0.0 < metrics["excluded_negatives"] <= 1.0
    else:
        assert 0.0 < metrics["excluded_negatives"] < 0.5
    moved = not all(np.array_equal(a, np.asarray(b)) for a, b in zip(jax.tree.leaves(before),
                                                                        jax.tree.leaves(state.goal_params)))
    assert moved == train_goal_space and ("goal_loss" in metrics) == train_goal_space
    trainer = Trainer(cfg, space)
    success = float(make_evaluate(trainer, 32)(state.params, state.goal_params, jax.random.key(1)))
    abstract = float(make_abstract_evaluate(trainer, 32, pool=128)(state.params, state.goal_params, jax.random.key(2)))
    assert 0.0 <= success <= 1.0 and 0.0 <= abstract <= 1.0


@pytest.mark.parametrize("seq_fraction,abstract_head", [(0.0, False), (1.0, True)])
def test_abstract_extra_relabels_each_row_concretely_and_abstractly(seq_fraction, abstract_head):
    """``abstract_extra``: the first relabeling is ``latent_sequence``'s concrete goal (the pool of the whole
    future sequence with ``seq_fraction`` 1, the state reached alone with 0), with nothing excluded; the second is
    the abstract one, with its satisfied negatives; training reports both losses, finite. ``abstract_head``: the
    second relabeling's critic is the last ``repr_dim`` of ``phi`` and ``psi``."""
    from learn.crl import buffer as rb
    from learn.crl.networks import head

    network = dataclasses.replace(TINY.network, abstract_head=abstract_head)
    cfg = dataclasses.replace(TINY, goals="latent_abstract", abstract_extra=True, updates_per_chunk=10,
                              max_seq_len=4, seq_fraction=seq_fraction, train_goal_space=False,
                              network=network)  # fmt: skip
    space = ScaledLiDARLattice(dataclasses.replace(SMALL_LATTICE, lattice_dim=TINY_OBS[0]), TINY_OBS)
    trainer = Trainer(cfg, space)
    update = trainer.make_update()
    state = trainer.make_init()(jax.random.key(0))
    for _ in range(2):
        state, metrics = update(state)
    metrics = {k: float(v) for k, v in metrics.items()}
    assert all(np.isfinite(v) for v in metrics.values()), metrics
    assert {"critic_infonce", "abstract/critic_infonce", "actor_q", "abstract/actor_q"} <= set(metrics)
    assert "excluded_negatives" not in metrics and 0.0 < metrics["abstract/excluded_negatives"] < 0.5
    batch = rb.sample_batch(state.buffer, jax.random.key(3), cfg.batch_size, cfg.episode_length,
                            cfg.loss.discount, trainer.max_seq, trainer.seq_fraction, features=True)  # fmt: skip
    assert int(batch.seq_len.max()) > 1  # every row carries its future sequence
    relabelings, _ = trainer._abstract_goals(state.goal_params, batch, jax.random.key(4))
    (concrete, none), (abstract, exclude) = relabelings
    assert none is None and exclude is not None and exclude.shape == (cfg.batch_size, cfg.batch_size)
    mask = batch.goal_mask if seq_fraction else batch.goal_mask & (jnp.arange(4)[None] == 0)
    np.testing.assert_allclose(concrete, space.pool({}, batch.goal_feat, mask), rtol=1e-6)
    assert not np.allclose(concrete, abstract)
    k = cfg.network.repr_dim
    psi = trainer.nets.goal.apply(state.params.goal, state.params.goal_stats.normalise(concrete))
    assert psi.shape == (cfg.batch_size, (2 if abstract_head else 1) * k)
    np.testing.assert_array_equal(head(trainer.nets, psi, 0), psi[:, :k])
    if abstract_head:
        np.testing.assert_array_equal(head(trainer.nets, psi, 1), psi[:, k:])
    with pytest.raises(ValueError, match="critic head 1 of 1"):
        head(trainer.nets.replace(sa=trainer.nets.sa.clone(config=TINY.network)), psi, 1)
    with pytest.raises(ValueError, match="abstract_extra"):
        dataclasses.replace(TINY, abstract_extra=True)
    with pytest.raises(ValueError, match="needs abstract_extra"):
        dataclasses.replace(TINY, goals="latent_abstract", network=network.__class__(abstract_head=True))


def test_abstract_extra_with_the_paper_space_keeps_its_abstract_critic_in_range():
    """The paper space's gradient join gives codes no single observation has; standardised by statistics of the
    concrete goals alone they were scaled by 1e3 (abstract InfoNCE 230 at batch 64, chance 4.2). The statistics
    cover both relabelings, so the abstract critic starts near chance like the concrete one."""
    network = dataclasses.replace(TINY.network, abstract_head=True)
    cfg = dataclasses.replace(TINY, goals="latent_abstract", abstract_extra=True, abstract_fraction=1.0,
                              updates_per_chunk=5, max_seq_len=4, network=network)  # fmt: skip
    init, update = make_train(cfg, make_goal_space(make_goal_config("paper"), TINY_OBS))
    state = init(jax.random.key(0))
    for _ in range(2):
        state, metrics = update(state)
    chance = np.log(cfg.batch_size)
    for name in ("critic_infonce", "abstract/critic_infonce"):
        assert 0.5 * chance < float(metrics[name]) < 2.0 * chance, (name, float(metrics[name]))


def test_abstract_targets_leave_the_start_outside_and_hold_their_states():
    import envs
    from learn.crl.evaluate import abstract_targets

    env = envs.make(envs.make_config("gridworld"), num_envs=64)
    space = make_goal_space(SMALL_LATTICE, env.spec.obs_shape)
    params = space.init(jax.random.key(0))
    states = env.sample_states(jax.random.key(1), 256)
    first = env.reset(jax.random.key(2))
    goals, centre, radius, valid = map(np.asarray, abstract_targets(space, params, states, first.pos, jax.random.key(3),
                                                                    region=25))  # fmt: skip
    assert goals.shape == (64, SMALL_LATTICE.lattice_dim) and valid.mean() > 0.9
    start_d = np.linalg.norm(np.asarray(first.pos) - centre, axis=-1)
    assert (start_d[valid] > radius[valid]).all()
    xy = np.asarray(states.pos)
    singles = np.asarray(space.encode_single(params, states.obs))
    for e in range(8):
        inside = np.linalg.norm(xy - centre[e], axis=-1) <= radius[e]
        assert inside.sum() >= 25
        np.testing.assert_allclose(goals[e], singles[inside].min(0), rtol=1e-6)


# -------------------------------------------------------------------------------- CLI: train, then zero-shot
@pytest.mark.slow
def test_train_cli_and_zero_shot_table_at_toy_size(tmp_path, monkeypatch):
    """``learn.crl.train --goals latent_abstract`` logs both successes; ``eval.zero_shot`` writes every Table-1
    reward and the shapes beyond it, for the lattice's join and its generator, and refuses to overwrite."""
    import envs
    from eval.criteria import CRITERIA
    from eval.zero_shot import BEYOND, main
    from learn.crl.run import make_goal_space_for, parse, train

    monkeypatch.setenv("C2A_TRACEBACK", "1")  # refusals raise here instead of exiting the test process
    run = tmp_path / "abs"
    # --max-wall-s 0: the tiny preset's 60 s once cut this run to one point on a loaded machine
    args = parse(["--env", "gridworld", "--preset", "tiny", "--goals", "latent_abstract", "--out", str(run),
                  "--updates-per-chunk", "5", "--eval-every", "1", "--ckpt-every", "2", "--eval-episodes", "16",
                  "--max-seq-len", "4", "--total-env-steps", str(2 * 5 * TINY.env_steps_per_update),
                  "--max-wall-s", "0"])  # fmt: skip
    space, params = make_goal_space_for(args)
    train(args, space, verbose=False, goal_params=params)
    saved = json.loads((run / "pretrain.json").read_text())
    assert [set(p) for p in saved] == [{"env_steps", "wall_s", "success", "abstract_success"}] * 2
    assert all(0.0 <= p["success"] <= 1.0 and 0.0 <= p["abstract_success"] <= 1.0 for p in saved)

    out = tmp_path / "zero_shot"
    flags = ["--run", f"abs={run}", "--out", str(out), "--episodes", "8", "--episode-length", "5", "--diverse",
             "256", "--generator-steps", "5"]
    main(flags)
    table = json.loads((out / "zero_shot.json").read_text())
    table1 = set(envs.make(TINY.env).rewards)
    beyond = {r for r, row in table.items() if row["category"] == BEYOND}
    assert table1 <= set(table) and beyond and set(table) == table1 | beyond
    for reward, row in table.items():
        assert set(row) == {"category", "abs", "abs-generator"}, reward
        for agent in ("abs", "abs-generator"):
            assert set(row[agent]) == set(CRITERIA)
            for mean, lo, hi in row[agent].values():
                assert np.isfinite([mean, lo, hi]).all() and lo <= mean <= hi and 0.0 <= mean <= 1.0
    text = (out / "zero_shot.md").read_text()
    assert "Rewards outside Table 1" in text and (out / "zero_shot_star.png").stat().st_size > 0
    assert text.count("95% Student-t interval over the runs") == 2  # Table-1 groups and the shapes beyond
    with pytest.raises(ValueError, match="already holds a zero-shot table"):
        main(flags)
    # A novel-reward table (same format; here this very table) beside the zero-shot agents.
    beside = tmp_path / "beside"
    main(flags[:2] + ["--out", str(beside)] + flags[4:] + ["--no-beyond", "--adapted", str(out / "zero_shot.json")])
    assert set(json.loads((beside / "zero_shot.json").read_text())) == table1
    text = (beside / "zero_shot.md").read_text()
    assert "| abs (adapted) |" in text and "abs-generator (adapted)" in text and "outside Table 1" not in text
