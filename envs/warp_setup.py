"""One place that initialises Warp for the whole project (quiet, cached kernels)."""

from __future__ import annotations

import functools
import os

import warp as wp

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
if os.environ.get("WARP_CACHE_PATH"):
    wp.config.kernel_cache_dir = os.environ["WARP_CACHE_PATH"]


@functools.cache
def init_warp() -> None:
    """Initialise Warp once per process. ``WARP_CACHE_PATH`` overrides where compiled kernels are kept."""
    wp.init()
