"""The novel-reward adaptation's data buffer (``eval/novel_rewards.py``)."""

import jax.numpy as jnp
import numpy as np

from eval.novel_rewards import _store_rows


def test_rounds_land_time_major_at_their_rows_and_keep_earlier_rounds():
    t, b, g = 3, 2, 4
    rounds = [np.arange(t * b * g, dtype=np.float32).reshape(t, b, g) + 100 * i for i in range(2)]  # f32[T, B, G]
    buffer = jnp.zeros((3 * t * b, g), jnp.float32)
    for i, goals in enumerate(rounds):
        buffer = _store_rows(buffer, jnp.asarray(goals), i * t * b)
    out = np.asarray(buffer)
    np.testing.assert_array_equal(out[: t * b], rounds[0].reshape(-1, g))  # step 0 of env 0, of env 1, step 1 ...
    np.testing.assert_array_equal(out[t * b : 2 * t * b], rounds[1].reshape(-1, g))
    np.testing.assert_array_equal(out[2 * t * b :], 0.0)  # rows of rounds not yet run stay empty
