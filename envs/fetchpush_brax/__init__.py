"""FetchPush on Brax's MJX pipeline: a gripper, a block and a table built from primitives, state or images."""

from envs.fetchpush_brax.env import OBS_DIM, FetchPush, FetchPushConfig, FetchPushState, state_obs

__all__ = ["OBS_DIM", "FetchPush", "FetchPushConfig", "FetchPushState", "state_obs"]
