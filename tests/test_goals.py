"""Goal spaces: pair labels, labellings, straight-through latents, masking, learning the subset relation, join /
meet, reward encoding, config records."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import envs
from learn.goals import (
    KINDS,
    LatticeConfig,
    ObservationalConfig,
    PairConfig,
    PairSampler,
    PaperConfig,
    PaperUsageConfig,
    RewardEncodingConfig,
    encode_reward,
    goal_config_from_record,
    goal_config_record,
    make_goal_config,
    make_goal_space,
)
from learn.goals.diagnostics import code_statistics, heldout_pair_metrics, shuffle_within_groups, single_goals
from learn.goals.labels import content_ids, trajectory_ids
from learn.goals.paper import PaperNet, categorical_kl, free_bits_kl, mix_uniform, straight_through, usage_deficit
from learn.goals.train import TrainConfig, make_update
from learn.metrics import linear_probe_auc, roc_auc

# ------------------------------------------------------------------------------------------------ pairs
NUM_TRAJ, LENGTH = 12, 32
SAMPLER = PairSampler(PairConfig(max_x=8, max_y=24, max_pieces=6))
sample_pairs = jax.jit(lambda key, ids: SAMPLER(key, ids, 256))


def python_contained(ids, x_idx, x_mask, y_idx, y_mask):
    flat = ids.reshape(-1)
    return np.array([
        set(flat[xi[xm]]) <= set(flat[yi[ym]]) for xi, xm, yi, ym in zip(x_idx, x_mask, y_idx, y_mask)
    ])  # fmt: skip


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num_values=st.sampled_from([6, 40, 10_000]))
def test_pair_labels_are_exact_containment(seed, num_values):
    """Every positive is contained and every negative is not, checked with Python sets; with many repeated
    identities (random walks revisiting cells) as well as with all-distinct ones."""
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, num_values, size=(NUM_TRAJ, LENGTH)).astype(np.int32)
    p = jax.tree.map(np.asarray, sample_pairs(jax.random.key(seed), ids))
    truth = python_contained(ids, p.x_idx, p.x_mask, p.y_idx, p.y_mask)
    np.testing.assert_array_equal(p.label > 0.5, truth)
    for idx, mask in ((p.x_idx, p.x_mask), (p.y_idx, p.y_mask)):
        assert mask[:, 0].all(), "every side holds at least one observation"
        assert np.all(np.diff(mask.astype(int), axis=1) <= 0), "valid steps come first"
        assert idx.min() >= 0 and idx.max() < NUM_TRAJ * LENGTH


UNBALANCED = PairSampler(PairConfig(max_x=8, max_y=24, max_pieces=6, balanced=False))
sample_unbalanced = jax.jit(lambda key, ids: UNBALANCED(key, ids, 256))
DISTINCT_IDS = np.arange(NUM_TRAJ * LENGTH, dtype=np.int32).reshape(NUM_TRAJ, LENGTH)


def test_pair_kinds_with_distinct_observations():
    """With no repeated observations the kinds have their intended labels (unbalanced: the positive-built kinds
    always positive), and segments stay in one trajectory."""
    p = jax.tree.map(np.asarray, sample_unbalanced(jax.random.key(0), DISTINCT_IDS))
    label = {name: p.label[p.kind == i] for i, name in enumerate(KINDS)}
    for name in ("subsegment", "composite"):
        assert label[name].size and (label[name] == 1).all(), name
    for name in ("reversed", "disjoint", "cross"):
        assert label[name].size and (label[name] == 0).all(), name
    for name in ("bag", "single"):
        assert 0.3 < label[name].mean() < 0.8, name
    for sample in (sample_unbalanced, sample_pairs):
        q = jax.tree.map(np.asarray, sample(jax.random.key(0), DISTINCT_IDS))
        for which in ("x", "y"):
            idx, mask = getattr(q, f"{which}_idx"), getattr(q, f"{which}_mask")
            sub = q.kind == KINDS.index("subsegment")
            for row, m in zip(idx[sub], mask[sub]):
                seg = row[m]
                assert len(set(seg // LENGTH)) == 1 and np.all(np.diff(seg) == 1), "a segment of one trajectory"
    lengths_x = p.x_mask.sum(1)[p.kind == KINDS.index("cross")]
    lengths_y = p.y_mask.sum(1)[p.kind == KINDS.index("cross")]
    assert np.mean(lengths_x == lengths_y) > 0.4, "half the cross-trajectory negatives are length-matched"


def test_balanced_pairs_leave_only_content_to_decide():
    """Balanced (the default): in every positive-built kind, a positive and a negative share each bucket of kind
    and lengths, so a rule of kind and lengths alone is at chance there, while the unbalanced sampler's
    ``subsegment`` and ``composite`` are decided by their kind alone."""
    key = jax.random.key(3)
    p = jax.tree.map(np.asarray, jax.jit(lambda k, i: SAMPLER(k, i, 8192))(key, DISTINCT_IDS))
    q = jax.tree.map(np.asarray, jax.jit(lambda k, i: UNBALANCED(k, i, 8192))(key, DISTINCT_IDS))

    def best_structural_accuracy(pairs, kind):  # the best labelling by x's length, or by y's
        rows = pairs.kind == KINDS.index(kind)
        label = pairs.label[rows]
        accuracies = []
        for bucket in (pairs.x_mask.sum(1)[rows], pairs.y_mask.sum(1)[rows]):
            right = sum(max(label[bucket == b].sum(), (1 - label[bucket == b]).sum()) for b in np.unique(bucket))
            accuracies.append(right / rows.sum())
        return max(accuracies), label.mean()

    for kind in ("subsegment", "composite", "bag", "single"):
        acc, positives = best_structural_accuracy(p, kind)
        assert 0.4 <= positives <= 0.6, (kind, positives)
        assert acc <= 0.6, (kind, acc)
    for kind in ("subsegment", "composite"):
        assert best_structural_accuracy(q, kind)[0] == 1.0, kind


def test_shuffle_within_groups_moves_rows_only_inside_their_group():
    groups = np.array([0, 0, 1, 1, 1, 2, 0, 3, 3])
    perm = shuffle_within_groups(jax.random.key(0), groups)
    assert sorted(perm) == list(range(len(groups)))
    np.testing.assert_array_equal(groups[perm], groups)
    moved = perm != np.arange(len(groups))
    np.testing.assert_array_equal(moved, np.bincount(groups)[groups] > 1)


def test_pair_config_validates():
    with pytest.raises(ValueError, match="weights"):
        PairConfig(weights=(1.0,))
    with pytest.raises(ValueError, match="max_x"):
        PairConfig(max_x=1)
    with pytest.raises(ValueError, match="lattice"):
        make_goal_config("hyperbolic")
    with pytest.raises(ValueError, match="lattice_dim"):
        LatticeConfig(lattice_dim=0)
    with pytest.raises(ValueError, match="usage_weight"):
        PaperUsageConfig(usage_weight=0.0)
    with pytest.raises(ValueError, match="unknown config"):
        make_goal_config("paper", lattice_dim=3)


@pytest.mark.parametrize("config", [LatticeConfig(lattice_dim=8), PaperConfig(hidden=32), PaperUsageConfig(),
                                    ObservationalConfig()])
def test_goal_config_records_round_trip(config):
    record = goal_config_record(config)
    assert record["kind"] == type(config).kind
    assert goal_config_from_record(record) == config
    assert type(make_goal_space(config, (8,))).kind in ("lattice", "paper", "observational")
    # Spaces of one config and shape are one space (share compiled functions); another config or shape is not.
    space = make_goal_space(config, (8,))
    assert space == make_goal_space(config, (8,)) and hash(space) == hash(make_goal_space(config, (8,)))
    assert space != make_goal_space(config, (9,)) and space != make_goal_space(LatticeConfig(lattice_dim=5), (8,))


# ------------------------------------------------------------------------------------- a synthetic world
NUM_CELLS, OBS_DIM, TRAJ_LEN = 24, 8, 24


def ring_walks(key, num):
    """Random walks on a ring of cells; each cell's observation is a fixed random vector."""
    k_obs, k_start, k_step = jax.random.split(key, 3)
    cell_obs = jax.random.normal(jax.random.key(7), (NUM_CELLS, OBS_DIM))
    start = jax.random.randint(k_start, (num, 1), 0, NUM_CELLS)
    steps = jax.random.choice(k_step, jnp.array([-1, 1]), (num, TRAJ_LEN - 1))
    cells = (start + jnp.concatenate([jnp.zeros((num, 1), jnp.int32), jnp.cumsum(steps, 1)], 1)) % NUM_CELLS
    return cell_obs[cells], cells.astype(jnp.int32), cell_obs


def small_config(kind, **kw):
    common = dict(obs_features=64, hidden=64, batch_size=128, learning_rate=1e-3,
                  pairs=PairConfig(max_x=8, max_y=20, max_pieces=5))  # fmt: skip
    extra = {"lattice": dict(lattice_dim=64), "paper": dict(gru_size=64, warmup_env_steps=0)}.get(kind)
    if extra is None:
        return make_goal_config(kind, **kw)
    return make_goal_config(kind, **{**common, **extra, **kw})


def train_small(kind, updates, seed=0, **kw):
    cfg = small_config(kind, **kw)
    space = make_goal_space(cfg, (OBS_DIM,))
    obs, ids, cell_obs = ring_walks(jax.random.key(seed), 200)
    tcfg = TrainConfig(goal_space=cfg, num_trajectories=200, trajectories_per_update=32, updates=updates,
                       chunk=updates)  # fmt: skip
    params = space.init(jax.random.key(seed + 1))
    tx, update = make_update(space, tcfg)
    params, _, metrics = update(params, tx.init(params), jnp.int32(0), jax.random.key(seed + 2), obs, ids)
    return space, params, cell_obs


@pytest.fixture(scope="module")
def lattice():
    return train_small("lattice", 400)


@pytest.fixture(scope="module")
def paper():
    """The paper space with a warm-up of 100 updates (reconstruction; the free-bits bound loosening to ln 16)."""
    return train_small("paper", 600, warmup_env_steps=100 * 16)


def test_lattice_learns_the_subset_relation(lattice):
    space, params, _ = lattice
    obs, ids, _ = ring_walks(jax.random.key(99), 100)  # held out
    metrics = heldout_pair_metrics(space, params, jax.random.key(5), obs, ids, n=1024)
    assert metrics["acc"] >= 0.9, metrics


def test_paper_space_reads_content(paper):
    """On balanced held-out pairs the paper's energy beats its accuracy with ``x`` shuffled among the pairs of its
    kind and length (what the pairs' structure alone gives) by a clear margin, and its codes tell the cells apart."""
    space, params, cell_obs = paper
    obs, ids, _ = ring_walks(jax.random.key(99), 100)
    metrics = heldout_pair_metrics(space, params, jax.random.key(5), obs, ids, n=1024)
    assert metrics["acc"] >= 0.7 and metrics["content_margin"] >= 0.15, metrics
    assert code_statistics(space, params, cell_obs)["confident_codes"] >= NUM_CELLS // 2


def test_paper_codes_are_one_hot_and_straight_through_has_gradients(paper):
    space, params, cell_obs = paper
    g = np.asarray(single_goals(space, params, cell_obs))
    blocks = g.reshape(len(g), 16, 16)
    assert set(np.unique(g)) <= {0.0, 1.0}
    np.testing.assert_array_equal(blocks.sum(-1), 1.0)

    def loss(params):
        feats = space.net.apply(params, cell_obs[:, None], method=PaperNet.features)
        logits = space.net.apply(params, feats, jnp.ones((NUM_CELLS, 1), bool), method=PaperNet.logits)
        code = straight_through(jax.random.key(0), logits).reshape(NUM_CELLS, -1)
        return jnp.sum(space.net.apply(params, code, code[::-1], method=PaperNet.energy_logit))

    grads = jax.grad(loss)(params)["params"]
    head = jax.tree.leaves(grads["head"])
    gru = jax.tree.leaves(grads["gru"])
    assert max(float(jnp.abs(x).max()) for x in head) > 0, "no gradient reached the latent head"
    assert max(float(jnp.abs(x).max()) for x in gru) > 0, "no gradient reached the GRU"


def test_paper_gru_of_the_loss_is_flaxs_gru_in_value_and_gradient():
    """The training loss's recurrence (input projections once per observation, gathered by index; rows longest
    first in blocks that stop when their sequences end; each step rematerialised in the gradient) computes what
    ``PaperNet.logits`` (flax's ``nn.RNN(nn.GRUCell)``) computes from the same observations: the same logits and the
    same gradient, over uneven blocks, with sequences of 1 to ``T`` steps that share observations."""
    config = PaperConfig(hidden=32, gru_size=24, obs_features=16, num_categoricals=4, num_classes=4)
    space = make_goal_space(config, (OBS_DIM,))
    params = space.init(jax.random.key(0))
    rows, steps, observations = 261, 9, 40
    feats = jax.random.normal(jax.random.key(1), (observations, 16))  # f32[M, F]
    idx = jax.random.randint(jax.random.key(4), (rows, steps), 0, observations)  # int32[N, T], repeats included
    lengths = jax.random.randint(jax.random.key(2), (rows,), 1, steps + 1).at[:2].set(jnp.array([1, steps]))
    mask = jnp.arange(steps)[None] < lengths[:, None]
    weights = jax.random.normal(jax.random.key(3), (rows, 4, 4))

    def of_gates(params):
        gates = space.net.apply(params, feats, method=PaperNet.gate_inputs)
        return jnp.sum(weights * space.net.apply(params, gates, idx, mask, method=PaperNet.logits_of_gates))

    def flax_gru(params):
        return jnp.sum(weights * space.net.apply(params, feats[idx], mask, method=PaperNet.logits))

    value, grads = jax.value_and_grad(of_gates)(params)
    expected, expected_grads = jax.value_and_grad(flax_gru)(params)
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(expected_grads)):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert float(jnp.abs(grads["params"]["gru"]["cell"]["hr"]["kernel"]).max()) > 0


@pytest.mark.parametrize("which", ["lattice", "paper"])
def test_padding_does_not_change_the_goal(which, request):
    space, params, cell_obs = request.getfixturevalue(which)
    seq = cell_obs[:5][None]  # f32[1, 5, D]
    padded = jnp.concatenate([seq, jnp.full((1, 7, OBS_DIM), 123.0)], axis=1)
    mask = jnp.arange(12)[None] < 5
    np.testing.assert_allclose(space.encode(params, padded, mask), space.encode(params, seq, jnp.ones((1, 5), bool)),
                               atol=1e-5)  # fmt: skip


def test_lattice_join_and_meet(lattice):
    space, params, cell_obs = lattice
    g = single_goals(space, params, cell_obs[:2])
    top, e_top = space.join(params, g, jax.random.key(0))
    np.testing.assert_allclose(e_top, 1.0)  # both below the join, exactly
    bottom, e_bottom = space.meet(params, g, jax.random.key(0))
    np.testing.assert_allclose(e_bottom, 1.0)
    e_start_up = space.energy(params, g, g[::-1])  # each start against the other
    assert np.all(np.asarray(e_top) >= np.asarray(e_start_up) - 1e-6)
    # The join of a set is the goal of the set as a sequence.
    np.testing.assert_allclose(top, space.encode(params, cell_obs[None, :2], jnp.ones((1, 2), bool))[0], rtol=1e-6)
    # A mask picks the members; the others do not move the exact join.
    g4 = single_goals(space, params, cell_obs[:4])
    masked, _ = space.join(params, g4, jax.random.key(0), mask=jnp.array([True, True, False, False]))
    np.testing.assert_array_equal(masked, top)


def test_paper_join_and_meet_beat_their_starts(paper):
    space, params, cell_obs = paper
    g = single_goals(space, params, cell_obs[:2])
    starts = jax.nn.one_hot(jax.random.randint(jax.random.key(3), (8, 16), 0, 16), 16).reshape(8, -1)
    up, e_up = space.join(params, g, jax.random.key(4))
    assert up.shape == (256,) and e_up.shape == (2,)
    np.testing.assert_array_equal(np.asarray(up).reshape(16, 16).sum(-1), 1.0)  # a one-hot code
    base_up = space.energy(params, g[None], starts[:, None]).sum(1)
    assert float(np.asarray(e_up).sum()) > float(base_up.max())
    down, e_down = space.meet(params, g, jax.random.key(5))
    base_down = space.energy(params, starts[:, None], g[None]).sum(1)
    assert float(np.asarray(e_down).sum()) > float(base_down.max())


def test_usage_deficit():
    """0 when every code is used equally across the batch, C log K when every row picks the same code."""
    uniform = jnp.tile(jnp.eye(4)[None] * 50.0, (1, 1, 1)).reshape(4, 1, 4)  # 4 rows, each its own code
    np.testing.assert_allclose(usage_deficit(uniform), 0.0, atol=1e-5)
    collapsed = jnp.broadcast_to(jnp.array([50.0, 0, 0, 0]), (4, 3, 4))
    np.testing.assert_allclose(usage_deficit(collapsed), 3 * np.log(4), rtol=1e-4)


def test_free_bits_kl_costs_nothing_below_its_bound_and_the_uniform_mix_keeps_every_class():
    logits = jnp.array([[[3.0, 0.0, 0.0, 0.0], [0.1, 0.0, 0.0, 0.0]]])  # f32[1, 2, 4]: one peaked, one near-flat
    kl = np.asarray(categorical_kl(logits))[0]
    p = np.asarray(jax.nn.softmax(logits, axis=-1))[0]
    np.testing.assert_allclose(kl, np.sum(p * np.log(p * 4), axis=-1), rtol=1e-3)
    bound = float((kl[0] + kl[1]) / 2)  # between the two
    np.testing.assert_allclose(free_bits_kl(logits, bound), kl[0] + bound, rtol=1e-5)
    grad = np.asarray(jax.grad(lambda z: free_bits_kl(z, bound))(logits))[0]
    assert np.abs(grad[0]).max() > 0 and np.abs(grad[1]).max() == 0, "no gradient below the bound"
    mixed = np.exp(np.asarray(mix_uniform(jnp.array([[80.0, 0.0, 0.0, 0.0]]), 0.01)))
    np.testing.assert_allclose(mixed.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(mixed[0, 1:], 0.01 / 4, rtol=1e-3)
    with pytest.raises(ValueError, match="kl_free_nats"):
        PaperConfig(num_classes=4, kl_free_nats=1.5)
    with pytest.raises(ValueError, match="recon_reduction"):
        PaperConfig(recon_reduction="median")


def test_warmup_bound_grows_and_stays_while_reconstruction_stops():
    space = make_goal_space(PaperConfig(warmup_env_steps=1000, kl_free_nats=1.2), (OBS_DIM,))
    at = {s: [float(v) for v in space.warmup_weights(jnp.int32(s))] for s in (0, 500, 999, 1000, 5000)}
    assert at[0] == [1.0, 1.0, 0.0] and at[500][2] == pytest.approx(0.6) and at[5000] == [0.0, 1.0, pytest.approx(1.2)]
    default = make_goal_space(PaperConfig(warmup_env_steps=1000), (OBS_DIM,))
    assert float(default.warmup_weights(jnp.int32(1000))[2]) == pytest.approx(np.log(16))  # the constraint is gone
    fade = make_goal_space(PaperConfig(warmup_env_steps=1000, kl_schedule="fade", recon_after_warmup=0.1), (OBS_DIM,))
    assert [float(v) for v in fade.warmup_weights(jnp.int32(500))] == [1.0, 0.5, 0.0]
    assert [float(v) for v in fade.warmup_weights(jnp.int32(2000))] == [pytest.approx(0.1), 0.0, 0.0]


def test_code_statistics_count_only_confident_codes(paper):
    space, params, cell_obs = paper
    stats = code_statistics(space, params, cell_obs)
    assert 0 <= stats["confident_codes"] <= NUM_CELLS and 0 < stats["code_max_prob"] <= 1
    assert 0 <= stats["code_entropy"] <= np.log(16) + 1e-5
    # Uniform categoricals (a head whose last layer is zero): every argmax a tie, no confident code.
    head = dict(params["params"]["head"])
    last = f"Dense_{len(head) - 1}"
    head[last] = jax.tree.map(jnp.zeros_like, head[last])
    zeroed = {"params": {**params["params"], "head": head}}
    flat_stats = code_statistics(space, zeroed, cell_obs)
    assert flat_stats["confident_codes"] == 0 and flat_stats["code_entropy"] == pytest.approx(np.log(16), rel=1e-5)
    assert code_statistics(make_goal_space(LatticeConfig(lattice_dim=8), (OBS_DIM,)), {}, cell_obs) == {}


@pytest.fixture(scope="module")
def paper_few_codes():
    """A paper space with 4 categoricals of 4 classes (256 codes: few enough to search exhaustively)."""
    return train_small("paper", 300, num_categoricals=4, num_classes=4)


def test_gradient_join_and_meet_reach_the_best_codes_of_an_exhaustive_search(paper_few_codes):
    """On a trained space of 256 codes, the gradient join and meet of sets of neighbouring cells reach at least 90 %
    of the way from the worst to the best objective over every code (``sum_i log E(g_i, g)``, and ``E(g, g_i)``)."""
    space, params, cell_obs = paper_few_codes
    codes = jax.nn.one_hot(jnp.stack(jnp.meshgrid(*[jnp.arange(4)] * 4, indexing="ij"), -1).reshape(-1, 4), 4)
    codes = codes.reshape(256, 16)  # f32[256, G]: every code
    reached = []
    for start in range(0, NUM_CELLS, 4):
        g = single_goals(space, params, cell_obs[start : start + 3])  # three neighbouring cells
        for op, up in (("join", True), ("meet", False)):
            best, _ = getattr(space, op)(params, g, jax.random.key(start))
            pairs = (g[None], codes[:, None]) if up else (codes[:, None], g[None])
            every = np.asarray(space.log_energy(params, *pairs)[0].sum(1))  # f32[256]
            found = float(space.log_energy(params, *((g, best[None]) if up else (best[None], g)))[0].sum())
            reached.append((found - every.min()) / max(every.max() - every.min(), 1e-9))
    assert min(reached) >= 0.9, reached


# ------------------------------------------------------------------------------------------------- labels
def test_content_ids_group_exactly_equal_vectors():
    """LiDAR: two observations share a content id exactly when they are equal (checked against numpy)."""
    env = envs.make("gridworld", max_range=3.0)
    obs, cells = env.diverse_trajectories(jax.random.key(0), 64, 32)
    flat = np.asarray(obs).reshape(-1, obs.shape[-1])
    ids = np.asarray(content_ids(obs, 1)).reshape(-1)
    _, exact = np.unique(flat, axis=0, return_inverse=True)
    same_id = ids[:, None] == ids[None, :]
    same_obs = exact.reshape(-1)[:, None] == exact.reshape(-1)[None, :]
    np.testing.assert_array_equal(same_id, same_obs)
    # Short-range LiDAR: cells that look alike share a content id (fewer ids than cells).
    assert len(np.unique(ids)) < len(np.unique(np.asarray(cells)))


def test_content_ids_of_images_group_only_near_identical_views():
    """Maze images: equal images share an id; images with one id differ by a few grey levels at most on average,
    far less than random pairs."""
    env = envs.make("maze", image_size=32)
    states = env.sample_states(jax.random.key(0), 2000)
    obs = np.asarray(states.obs)
    ids = np.asarray(content_ids(jnp.asarray(obs), 3))
    np.testing.assert_array_equal(np.asarray(content_ids(jnp.asarray(obs[:5]), 3)), ids[:5])  # deterministic
    values, counts = np.unique(ids, return_counts=True)
    within = [np.abs(obs[ids == v][0].astype(int) - obs[ids == v][1].astype(int)).mean() for v in values[counts > 1]]
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, len(obs), 200), rng.integers(0, len(obs), 200)
    across = np.abs(obs[a].astype(int) - obs[b].astype(int)).mean()
    assert len(values) > 0.5 * len(obs)
    if within:
        assert np.mean(within) < 0.25 * across, (np.mean(within), across)


def test_lattice_gradients_do_not_depend_on_the_labelling():
    """GridWorld (long-range LiDAR): the lattice's loss gradient on one batch is identical under temporal,
    content and state labels. Where x's observations all occur in y the min-pool makes the violation exactly 0,
    so a label that differs only there has no gradient; content and state labels differ only on cells that look
    identical."""
    env = envs.make("gridworld")
    obs, cells = env.diverse_trajectories(jax.random.key(1), 32, 32)
    space = make_goal_space(small_config("lattice"), env.spec.obs_shape)
    params = space.init(jax.random.key(2))
    grad = jax.jit(jax.grad(lambda p, ids: space.loss(p, obs, ids, jax.random.key(3), 0)[0]))  # compiled once
    grads = {labels: grad(params, trajectory_ids(labels, obs, 1, cells)) for labels in ("temporal", "content", "state")}
    for labels in ("content", "state"):
        diff = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), grads[labels], grads["temporal"])
        assert max(jax.tree.leaves(diff)) == 0.0, (labels, diff)


def test_traversal_figure_rows_per_goal_space(tmp_path):
    """The traversal figure (paper Figure 1) draws one row per space on the same samples. The lattice's join is
    exact: every observation of a level is under its join (energy exactly 1 inside), trained or not."""
    from eval.goal_demo import GoalDemoConfig
    from eval.goal_eval import traversal_figure, traversal_levels

    env = envs.make("gridworld")
    lattice = make_goal_space(small_config("lattice"), env.spec.obs_shape)
    spaces = {"lattice": (lattice, lattice.init(jax.random.key(0))),
              "observational": (make_goal_space(ObservationalConfig(), env.spec.obs_shape), {})}  # fmt: skip
    out = traversal_figure(env, spaces, jax.random.key(1), tmp_path / "traversal.png", num_samples=2000)
    levels = [title for title, _ in traversal_levels(env)]
    assert list(out) == ["lattice", "observational"] and (tmp_path / "traversal.png").stat().st_size > 0
    assert all([row["level"] for row in rows] == levels for rows in out.values())
    assert all(row["energy_inside"] == pytest.approx(1.0, abs=1e-6) for row in out["lattice"])
    assert out["lattice"][-1]["energy_outside"] is None  # "everything" has no outside
    with pytest.raises(ValueError, match="at least one goal space"):
        traversal_figure(env, {}, jax.random.key(1), tmp_path / "none.png")
    for bad in (("paper",), ("lattice", "lattice"), ("lattice", "ours")):
        with pytest.raises(ValueError, match="spaces must be distinct names"):
            GoalDemoConfig(spaces=bad)


def test_state_labels_need_state_ids():
    with pytest.raises(ValueError, match="observation ids"):
        trajectory_ids("state", jnp.zeros((2, 3, 4)), 1, None)
    with pytest.raises(ValueError, match="labels"):
        trajectory_ids("cells", jnp.zeros((2, 3, 4)), 1, None)


# -------------------------------------------------------------------------------------- reward encoding
def test_reward_encoding_separates_a_region(lattice):
    space, params, cell_obs = lattice
    reward = (jnp.arange(NUM_CELLS) < 6).astype(jnp.float32)  # an arc of the ring
    goals = single_goals(space, params, cell_obs)
    for cfg in (RewardEncodingConfig(method="join"), RewardEncodingConfig()):
        target, _ = encode_reward(space, params, goals, reward, jax.random.key(0), cfg)
        auc = roc_auc(np.asarray(space.rank_score(params, goals, target)), reward)
        assert auc >= 0.9, (cfg.method, auc)
    obs_space = make_goal_space(ObservationalConfig(), (OBS_DIM,))
    target, info = encode_reward(obs_space, {}, cell_obs, reward, jax.random.key(0), RewardEncodingConfig(steps=200))
    assert np.isfinite(np.asarray(target)).all() and np.isfinite(float(info["loss"]))


def test_rank_score_ranks_goals_whose_energy_underflows(lattice):
    """AUCs rank by ``rank_score`` (log E): for a target far above every goal, the lattice's ``exp(-v)`` is 0 in
    float32 for all of them (v above about 104), yet the log energies stay apart; near the target they are the
    log of the energies."""
    space, params, cell_obs = lattice
    goals = single_goals(space, params, cell_obs)  # f32[C, G]
    near = goals[0]
    rank_near = np.asarray(space.rank_score(params, goals, near))  # f32[C]
    np.testing.assert_allclose(np.exp(rank_near), np.asarray(space.score(params, goals, near)), rtol=1e-5, atol=1e-7)
    far = near + 200.0
    rank_far = np.asarray(space.rank_score(params, goals, far))
    assert np.all(np.asarray(space.score(params, goals, far)) == 0.0)  # every energy underflows
    closest = rank_far >= np.median(rank_far)
    assert np.isfinite(rank_far).all() and 0 < closest.sum() < len(closest)
    assert roc_auc(rank_far, closest) == 1.0
    assert roc_auc(np.asarray(space.score(params, goals, far)), closest) == 0.5  # what ranking by E gave


def test_generator_warm_start_continues(lattice):
    """A generator started from the previous one's parameters continues from there (equal budgets per round)."""
    space, params, cell_obs = lattice
    reward = (jnp.arange(NUM_CELLS) < 6).astype(jnp.float32)
    goals = single_goals(space, params, cell_obs)
    cfg = RewardEncodingConfig(steps=100)
    _, first = encode_reward(space, params, goals, reward, jax.random.key(0), cfg)
    _, again = encode_reward(space, params, goals, reward, jax.random.key(1), cfg, init=first["generator"])
    _, fresh = encode_reward(space, params, goals, reward, jax.random.key(1), cfg)
    assert float(again["loss"]) < float(fresh["loss"])


def test_paper_space_joins_rewarding_goals(paper):
    """``method="join"`` works for every space: for the paper's it is the gradient join (a one-hot code)."""
    space, params, cell_obs = paper
    goals = single_goals(space, params, cell_obs)
    target, _ = encode_reward(space, params, goals, (jnp.arange(NUM_CELLS) < 6).astype(jnp.float32),
                              jax.random.key(0), RewardEncodingConfig(method="join"))  # fmt: skip
    np.testing.assert_array_equal(np.asarray(target).reshape(16, 16).sum(-1), 1.0)


def test_reward_goal_features_give_each_space_its_own_energy(paper, lattice):
    """The reward encoding reads data goals through ``reward_goal_features`` once (the paper's space keeps its
    energy MLP's first layer there); the energy it computes from them is the space's ``log_energy``."""
    for (space, params, cell_obs), width in ((paper, paper[0].config.hidden), (lattice, lattice[0].goal_dim)):
        goals = single_goals(space, params, cell_obs)  # f32[N, G]
        target = goals[3:4]
        features = space.reward_goal_features(params, goals)
        assert features.shape == (len(goals), width)
        want = space.log_energy(params, goals, target)
        got = space.reward_log_energy(params, features, target, (1.0, 0.0))
        for w, g in zip(want, got):
            np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-5)


def test_roc_auc():
    assert roc_auc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert roc_auc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert roc_auc([0.5, 0.5, 0.5, 0.5], [0, 1, 0, 1]) == 0.5
    with pytest.raises(ValueError):
        roc_auc([0.1, 0.2], [1, 1])


def test_linear_probe_auc_reads_what_features_hold():
    rng = np.random.default_rng(0)
    label = rng.random(4000) < 0.3  # bool[4000]
    noise = rng.normal(size=(4000, 5))
    held = np.c_[noise[:, :4], label + 0.3 * noise[:, 4]]  # the label in one coordinate, under noise
    assert linear_probe_auc(held[:3000], label[:3000], held[3000:], label[3000:]) > 0.95
    mixed = held @ rng.normal(size=(5, 5))  # the same information spread over every coordinate
    assert linear_probe_auc(mixed[:3000], label[:3000], mixed[3000:], label[3000:]) > 0.95
    assert abs(linear_probe_auc(noise[:3000], label[:3000], noise[3000:], label[3000:]) - 0.5) < 0.05
    with pytest.raises(ValueError, match="both positive and negative"):
        linear_probe_auc(noise, np.ones(4000), noise, label)
    with pytest.raises(ValueError, match=r"\[N, D\]"):
        linear_probe_auc(noise, label, noise[:, :3], label)
