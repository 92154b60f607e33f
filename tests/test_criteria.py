"""The paper's performance criteria on hand-made reward traces."""

import numpy as np
import pytest

from eval.criteria import CRITERIA, episode_criteria, group_intervals, group_means, mean_interval, normalise


def test_criteria_on_hand_made_traces():
    traces = np.array([
        [0, 0, 1, 1, 0, 1, 1, 1],  # reached at step 2, runs 2 and 3, ends at reward
        [0, 0, 0, 0, 0, 0, 0, 0],  # never
        [1, 1, 1, 1, 1, 1, 1, 1],  # always
        [1, 0, 0, 0, 0, 0, 0, 0],  # once, at the start
    ])  # fmt: skip
    c = episode_criteria(traces)
    np.testing.assert_allclose(c["attainment"], [1, 0, 1, 1])
    np.testing.assert_allclose(c["total_reward"], [5 / 8, 0, 1, 1 / 8])
    np.testing.assert_allclose(c["final_reward"], [1, 0, 1, 0])
    np.testing.assert_allclose(c["final_streak"], [3 / 8, 0, 1, 0])
    np.testing.assert_allclose(c["max_streak"], [3 / 8, 0, 1, 1 / 8])
    np.testing.assert_allclose(c["avg_streak"], [2.5 / 8, 0, 1, 1 / 8])
    np.testing.assert_allclose(c["speed"], [1 - 2 / 8, 0, 1, 1])


def test_interval_and_normalisation():
    mean, low, high = mean_interval([1.0, 2.0, 3.0])
    # std 1 over 3 seeds: half-width t(0.975, 2) / sqrt(3) = 4.303 / 1.732
    assert mean == 2.0 and np.isclose(high - mean, 4.3027 / np.sqrt(3), atol=1e-3)
    assert np.isclose(mean - low, high - mean)
    assert mean_interval([4.0]) == [4.0, 4.0, 4.0]
    table = {"a": dict.fromkeys(CRITERIA, 0.2), "b": dict.fromkeys(CRITERIA, 0.6)}
    norm = normalise(table)
    assert norm["a"]["speed"] == 0.0 and norm["b"]["speed"] == 1.0
    with pytest.raises(KeyError):
        normalise({"a": {"speed": 1.0}})


def test_group_means_normalise_over_all_rewards_and_agents():
    """A.4: a criterion is normalised over every (reward, agent) entry of the env before the group means, so a
    small gap between two agents stays small (normalising the group means instead would make it 0 versus 1)."""
    row = lambda v: dict.fromkeys(CRITERIA, v)
    per_reward = {"a": {"r1": row(0.0), "r2": row(1.0), "r3": row(0.5)},
                  "b": {"r1": row(0.1), "r2": row(0.9), "r3": row(0.5)}}
    categories = {"r1": "spatial", "r2": "spatial", "r3": "observational"}
    groups = group_means(per_reward, categories)
    assert set(groups) == {"a / spatial", "a / observational", "b / spatial", "b / observational"}
    np.testing.assert_allclose(groups["a / spatial"]["speed"], 0.5)  # (0 + 1) / 2
    np.testing.assert_allclose(groups["b / spatial"]["speed"], 0.5)  # (0.1 + 0.9) / 2
    np.testing.assert_allclose(groups["b / observational"]["speed"], 0.5)
    raw = group_means(per_reward, categories, normalised=False)
    np.testing.assert_allclose(raw["b / spatial"]["total_reward"], 0.5)


def test_group_intervals_spread_over_runs():
    """A group's interval is over runs of the run's mean over the group's rewards (and episodes); its mean is the
    raw group mean of the per-reward means."""
    categories = {"r1": "spatial", "r2": "spatial", "r3": "observational"}
    run = lambda a, b, c: {r: dict.fromkeys(CRITERIA, np.array([v, v])) for r, v in zip(categories, (a, b, c))}
    runs = [run(0.0, 1.0, 0.2), run(1.0, 2.0, 0.2), run(2.0, 3.0, 0.2)]  # spatial group per run: 0.5, 1.5, 2.5
    out = group_intervals({"a": runs}, categories)
    assert set(out) == {"a / spatial", "a / observational"}
    np.testing.assert_allclose(out["a / spatial"]["speed"], mean_interval([0.5, 1.5, 2.5]))
    np.testing.assert_allclose(out["a / observational"]["speed"], [0.2, 0.2, 0.2])
    means = {"a": {r: {c: np.mean([np.mean(x[r][c]) for x in runs]) for c in CRITERIA} for r in categories}}
    raw = group_means(means, categories, normalised=False)
    np.testing.assert_allclose(out["a / spatial"]["attainment"][0], raw["a / spatial"]["attainment"])
