"""The FetchPush scene as MJCF built from primitives with the Fetch task's dimensions (Gymnasium-Robotics).

=============  ==========================================================================================
table          box centred at ``(1.3, 0.75, 0.2)``, half-sizes ``(0.25, 0.35, 0.2)``: top at ``z = 0.4``,
               ``x in [1.05, 1.55]``, ``y in [0.4, 1.1]`` (Fetch's ``table0``)
block          5 cm cube (half-size 0.025, 2 kg as Fetch's ``object0``) on a free joint, resting at
               ``z = 0.425``
gripper        Fetch's end effector pointing down, on three slide joints ``x, y, z`` driven by position
               servos that track the mocap-like target; the grip point (Fetch's ``robot0:grip``) is the
               body origin. Its parts, measured on FetchPush-v4 relative to the grip point: two finger
               boxes (Fetch's, half-sizes ``(0.0135, 0.007, 0.0385)`` at ``y = +-0.008``, ``z = +0.02``:
               the tips 1.85 cm below the grip), the ``gripper_link`` (a box over the fingers), the
               ``wrist_roll_link`` (a sphere) and the ``wrist_flex_link`` (a vertical capsule). FetchPush
               blocks the fingers closed, 3 mm apart: physics collides them with the block as one box
               (their union, ``FINGERS_HALF``); the renderer draws the two boxes and the other parts
               (``camera.py``), which have no contacts
floor          plane at ``z = 0``; rendered with Fetch's extent (``x in [-0.05, 1.65]``, ``y in [0.05,
               1.45]``), Fetch's green sky beyond it
=============  ==========================================================================================

Contacts: the block touches the table, the floor and the fingers; the gripper does not collide with the table
(its target is clipped above it, as Fetch's arm stops it). The upper parts have no contacts: with the grip at
``z >= 0.42`` the ``gripper_link`` stays above a standing block's top. One finger box instead of two makes
12 contacts (48 constraint rows) instead of 16 (64): 24 % more env steps per CPU second (B = 1024, state).

Solver: Newton, 4 iterations (``docs/traps.md``, "MJX / Brax on the 2-core CPU"), 4 line-search steps: MJX runs its line
search as a scan of ``ls_iterations`` steps, each computed for every env under ``vmap`` however early it converged. 4
steps instead of 8 gave identical rollouts of 64 envs over 25 block-pushing steps and, over 50 steps, the same
block positions to 1 mm in 255 of 256 envs (the other's search hit the cap), for 17 % more env steps per CPU
second. 0.002 s timestep, 20 substeps per env step (25 Hz control).

Colours are Fetch's materials (``shared.xml``, ``robot.xml``): a white table, a dark block and floor, white
gripper links, grey fingers, a blue wrist.
"""

from __future__ import annotations

import numpy as np

TABLE_POS = np.array([1.3, 0.75, 0.2], np.float32)
TABLE_HALF = np.array([0.25, 0.35, 0.2], np.float32)
TABLE_TOP = float(TABLE_POS[2] + TABLE_HALF[2])  # 0.4
BLOCK_HALF = 0.025
BLOCK_REST_Z = TABLE_TOP + BLOCK_HALF  # 0.425
FLOOR_CENTRE = np.array([0.8, 0.75], np.float32)  # Fetch's floor0 (rendered extent)
FLOOR_HALF = np.array([0.85, 0.70], np.float32)

# The gripper's parts relative to the grip point (world axes; the gripper never rotates).
FINGER_HALF = np.array([0.0135, 0.007, 0.0385], np.float32)  # each finger box (Fetch's)
FINGER_Y = 0.008  # the fingers' centres at y = +-0.008 (closed: 3 mm apart)
FINGER_Z = 0.02  # their centres above the grip point: tips at the grip's height minus 0.0185
FINGERS_HALF = np.array([FINGER_HALF[0], FINGER_Y + FINGER_HALF[1], FINGER_HALF[2]], np.float32)  # union
FINGER_TIP = FINGER_Z - float(FINGER_HALF[2])  # -0.0185
GRIP_Z_MIN = TABLE_TOP - FINGER_TIP + 0.0015  # 0.42: the lowest grip, fingertips 1.5 mm above the table
FETCH_PUSH_GRIP_Z = 0.4136  # FetchPush's initial grip height (its arm presses the fingers 5 mm into the table)
# The episode's start: FetchPush's grip x, y, and its height raised to the lowest one our gripper, which does not
# collide with the table, can hold (6.4 mm above Fetch's): the fingers at the block's level, ready to push.
# (Pick-and-place starts 0.2 m higher, at 0.555.)
GRIPPER_HOME = np.array([1.3419, 0.7491, max(GRIP_Z_MIN, FETCH_PUSH_GRIP_Z)], np.float32)
LINK_HALF = np.array([0.04, 0.0635, 0.061], np.float32)  # gripper_link box
LINK_Z = 0.113
WRIST_ROLL_RADIUS = 0.052  # wrist_roll_link sphere
WRIST_ROLL_Z = 0.19
WRIST_FLEX_RADIUS = 0.053  # wrist_flex_link capsule (vertical axis): its full width from the ring's top
WRIST_FLEX_HALF_LENGTH = 0.057  # (z = 0.21) up, the lower cap hidden in the ring and the link, top at 0.377
WRIST_FLEX_Z = 0.267

TIMESTEP = 0.002
N_SUBSTEPS = 20

# Colours (RGB in [0, 1]) shared with the renderer: Fetch's materials.
RGB_TABLE = (0.93, 0.93, 0.93)
RGB_BLOCK = (0.2, 0.2, 0.2)
RGB_FINGER = (0.356, 0.361, 0.376)
RGB_LINK = (1.0, 1.0, 1.0)
RGB_WRIST = (0.086, 0.506, 0.767)
RGB_FLOOR = (0.2, 0.2, 0.2)
RGB_SKY = (0.451, 0.863, 0.573)  # Fetch's gradient skybox as MuJoCo renders it, (115, 220, 146)


def _v(a) -> str:
    return " ".join(f"{float(x):.6g}" for x in a)


def fetchpush_xml(kp: float = 4000.0, kv: float = 200.0) -> str:
    """The MJCF of the scene. ``kp`` / ``kv``: the gripper's position-servo stiffness and damping
    (N/m, N s/m)."""
    home = GRIPPER_HOME
    floor_pos = f"{FLOOR_CENTRE[0]:.6g} {FLOOR_CENTRE[1]:.6g} 0"
    return f"""
<mujoco model="fetchpush_primitives">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" iterations="4" ls_iterations="4" solver="Newton" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="1" conaffinity="1" friction="1 0.005 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="{_v(FLOOR_HALF)} 0.1" pos="{floor_pos}" rgba="{_v(RGB_FLOOR)} 1"/>
    <geom name="table" type="box" pos="{_v(TABLE_POS)}" size="{_v(TABLE_HALF)}" rgba="{_v(RGB_TABLE)} 1"/>
    <body name="gripper" pos="{_v(home)}" gravcomp="1">
      <joint name="grip_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="grip_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="grip_z" type="slide" axis="0 0 1" damping="0"/>
      <geom name="gripper_link" type="box" pos="0 0 {LINK_Z:.6g}" size="{_v(LINK_HALF)}" mass="0.5"
            contype="0" conaffinity="0" rgba="{_v(RGB_LINK)} 1"/>
      <geom name="fingers" type="box" pos="0 0 {FINGER_Z:.6g}" size="{_v(FINGERS_HALF)}" mass="0.2"
            contype="2" conaffinity="0" rgba="{_v(RGB_FINGER)} 1"/>
    </body>
    <body name="block" pos="{home[0]:.6g} {home[1]:.6g} {BLOCK_REST_Z:.6g}">
      <freejoint name="block"/>
      <geom name="block" type="box" size="{BLOCK_HALF} {BLOCK_HALF} {BLOCK_HALF}" mass="2"
            contype="1" conaffinity="3" rgba="{_v(RGB_BLOCK)} 1"/>
    </body>
  </worldbody>
  <actuator>
    <position name="act_x" joint="grip_x" kp="{kp}" kv="{kv}"/>
    <position name="act_y" joint="grip_y" kp="{kp}" kv="{kv}"/>
    <position name="act_z" joint="grip_z" kp="{kp}" kv="{kv}"/>
  </actuator>
</mujoco>
"""
