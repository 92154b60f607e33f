"""FetchPush's library of novel rewards (paper Table 1), each ``state -> f32[B]`` in {0, 1}.

==========================  ========  ====================================================================
name                        category  1 when
==========================  ========  ====================================================================
``gripper_off_table``       gripper   the grip point's ``(x, y)`` is outside the table top's rectangle
``gripper_table_border``    gripper   it is over the table, within ``border`` of one of its edges
``gripper_region_<r>``      gripper   it is over the table's half ``r``: ``top`` (``y`` above the centre,
                                      far from the camera), ``bottom``, ``left`` (``x`` below the
                                      centre: left in the image), ``right``
``block_off_table``         object    the block's centre is outside the table rectangle or below the
                                      table top (it fell)
``block_table_border``      object    it is on the table, within ``border`` of an edge
``block_region_<r>``        object    it is on the table's half ``r`` (as for the gripper)
==========================  ========  ====================================================================

Positions come from ``state.pos: f32[B, 6]`` (gripper ``x, y, z``, block ``x, y, z``).
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.core import NovelReward
from envs.fetchpush_brax.scene import TABLE_HALF, TABLE_POS, TABLE_TOP

REGIONS = ("top", "left", "bottom", "right")


def _over_table(xy):
    dx = jnp.abs(xy[:, 0] - TABLE_POS[0])
    dy = jnp.abs(xy[:, 1] - TABLE_POS[1])
    return (dx <= TABLE_HALF[0]) & (dy <= TABLE_HALF[1]), dx, dy


def _region(xy, region: str):
    if region == "top":
        return xy[:, 1] > TABLE_POS[1]
    if region == "bottom":
        return xy[:, 1] < TABLE_POS[1]
    if region == "left":
        return xy[:, 0] < TABLE_POS[0]
    return xy[:, 0] > TABLE_POS[0]


def _make(offset: int, is_block: bool, border: float) -> dict[str, NovelReward]:
    who = "block" if is_block else "gripper"
    category = "object" if is_block else "gripper"

    def on_table(state):
        xyz = state.pos[:, offset : offset + 3]  # f32[B, 3]
        over, dx, dy = _over_table(xyz[:, :2])
        if is_block:
            over = over & (xyz[:, 2] >= TABLE_TOP)
        return xyz, over, dx, dy

    def off(state):
        _, over, _, _ = on_table(state)
        return (~over).astype(jnp.float32)

    def edge(state):
        _, over, dx, dy = on_table(state)
        near = (dx >= TABLE_HALF[0] - border) | (dy >= TABLE_HALF[1] - border)
        return (over & near).astype(jnp.float32)

    out = {
        f"{who}_off_table": NovelReward(f"{who}_off_table", category, off, f"the {who} is off the table"),
        f"{who}_table_border": NovelReward(
            f"{who}_table_border", category, edge, f"the {who} is within {border} m of a table edge"
        ),
    }
    for region in REGIONS:

        def fn(state, region=region):
            xyz, over, _, _ = on_table(state)
            return (over & _region(xyz[:, :2], region)).astype(jnp.float32)

        name = f"{who}_region_{region}"
        out[name] = NovelReward(name, category, fn, f"the {who} is over the table's {region} half")
    return out


def make_rewards(border: float) -> dict[str, NovelReward]:
    """The 12 rewards (6 gripper, 6 object) of the table above; ``border`` in metres."""
    return {**_make(0, False, border), **_make(3, True, border)}
