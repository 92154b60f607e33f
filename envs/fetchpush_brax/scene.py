"""The FetchPush scene as MJCF built from primitives with the Fetch task's dimensions (Gymnasium-Robotics).

=============  ==========================================================================================
table          box centred at ``(1.3, 0.75, 0.2)``, half-sizes ``(0.25, 0.35, 0.2)``: top at ``z = 0.4``,
               ``x in [1.05, 1.55]``, ``y in [0.4, 1.1]`` (Fetch's ``table0``)
block          5 cm cube (half-size 0.025, 2 kg as Fetch's ``object0``) on a free joint, resting at
               ``z = 0.425``
gripper        Fetch's end effector reduced to its working parts: a palm box and two closed finger boxes
               (FetchPush blocks the gripper), on three slide joints ``x, y, z`` driven by position servos
               that track the mocap-like target; the grip point (Fetch's ``robot0:grip``) is the body
               origin, between the finger tips
floor          plane at ``z = 0``
=============  ==========================================================================================

Contacts: the block touches the table, the floor and the fingers; the gripper does not collide with the table
(its target is clipped above it, as Fetch's arm stops it). The palm has no contacts: with the grip at
``z >= 0.41`` its underside stays above a standing block's top, and dropping its box-box pair was 17 % faster
(B = 256, state: 1,121 vs 959 env steps/s). Solver: Newton, 4 iterations, 8 line-search
steps (DESIGN.md, "Known traps"); 0.002 s timestep, 20 substeps per env step (25 Hz control).
"""

from __future__ import annotations

import numpy as np

TABLE_POS = np.array([1.3, 0.75, 0.2], np.float32)
TABLE_HALF = np.array([0.25, 0.35, 0.2], np.float32)
TABLE_TOP = float(TABLE_POS[2] + TABLE_HALF[2])  # 0.4
BLOCK_HALF = 0.025
BLOCK_REST_Z = TABLE_TOP + BLOCK_HALF  # 0.425
GRIPPER_HOME = np.array([1.3419, 0.7491, 0.555], np.float32)  # Fetch's initial grip position
FINGER_HALF = np.array([0.02, 0.006, 0.025], np.float32)  # finger box half-sizes
FINGER_GAP = 0.02  # half the distance between the fingers' centres (closed on nothing)
FINGER_Z = 0.02  # finger centre above the grip point: tips at the grip point's height minus 0.005
PALM_HALF = np.array([0.03, 0.035, 0.012], np.float32)
PALM_Z = FINGER_Z + FINGER_HALF[2] + PALM_HALF[2]
TIMESTEP = 0.002
N_SUBSTEPS = 20

# Colours (RGB in [0, 1]) shared with the renderer.
RGB_TABLE = (0.55, 0.40, 0.25)
RGB_BLOCK = (0.85, 0.15, 0.15)
RGB_FINGER = (0.25, 0.25, 0.3)
RGB_PALM = (0.45, 0.45, 0.5)
RGB_FLOOR = (0.35, 0.42, 0.35)
RGB_SKY = (0.70, 0.78, 0.88)


def _v(a) -> str:
    return " ".join(f"{float(x):.6g}" for x in a)


def fetchpush_xml(kp: float = 4000.0, kv: float = 200.0) -> str:
    """The MJCF of the scene. ``kp`` / ``kv``: the gripper's position-servo stiffness and damping
    (N/m, N s/m)."""
    home = GRIPPER_HOME
    return f"""
<mujoco model="fetchpush_primitives">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" iterations="4" ls_iterations="8" solver="Newton" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <geom contype="1" conaffinity="1" friction="1 0.005 0.0001" solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 0" rgba="{_v(RGB_FLOOR)} 1"/>
    <geom name="table" type="box" pos="{_v(TABLE_POS)}" size="{_v(TABLE_HALF)}" rgba="{_v(RGB_TABLE)} 1"/>
    <body name="gripper" pos="{_v(home)}" gravcomp="1">
      <joint name="grip_x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="grip_y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="grip_z" type="slide" axis="0 0 1" damping="0"/>
      <geom name="palm" type="box" pos="0 0 {PALM_Z:.6g}" size="{_v(PALM_HALF)}" mass="0.5"
            contype="0" conaffinity="0" rgba="{_v(RGB_PALM)} 1"/>
      <geom name="finger_l" type="box" pos="0 {FINGER_GAP:.6g} {FINGER_Z:.6g}" size="{_v(FINGER_HALF)}"
            mass="0.1" contype="2" conaffinity="0" rgba="{_v(RGB_FINGER)} 1"/>
      <geom name="finger_r" type="box" pos="0 {-FINGER_GAP:.6g} {FINGER_Z:.6g}" size="{_v(FINGER_HALF)}"
            mass="0.1" contype="2" conaffinity="0" rgba="{_v(RGB_FINGER)} 1"/>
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
