"""Shared test settings: the ``slow`` marker (``make test`` runs every test; ``make test-fast`` skips the slow
ones, though too many tests of 10 s and more are not yet marked to make it much faster), one persistent XLA compilation
cache for the whole session, so that a program compiled once (an env step inside an agent's update, say) is not compiled
again for the next seed or the next test, and the groups of ``make test``'s two pytest-xdist workers (``--dist
loadgroup``): a module's tests run in one worker, sharing its module fixtures and compiled functions, and each
end-to-end pipeline of ``test_paper.py`` runs first in its env's group. Most of the suite's time is XLA
compilation, which runs on one core: two workers keep both cores busy. (LLVM's optimisation passes off,
``--xla_backend_optimization_level=0``, was measured once from a cold cache:
the suite took 1,596 s with it and 2,160 s without; from a warm cache, without it, 804 s. With it and a warm
cache is not measured (unoptimised code runs slower), so it is not on.)"""

from __future__ import annotations

import os
import tempfile

import jax
import pytest

CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "c2a-test-xla-cache"))
jax.config.update("jax_compilation_cache_dir", CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes more than about 10 s on a 2-core CPU (skipped by make test-fast)")


def _serialise_ast_parse() -> None:
    """Let one thread at a time run ``ast.parse`` in the test processes.

    CPython 3.11.7 keeps the AST conversion's recursion counter per interpreter, not per thread: when another
    thread's ``ast.parse`` runs while one is converting (a garbage collection inside the conversion runs Python
    finalizers, which hand the GIL over), the first raises ``SystemError: AST constructor recursion depth mismatch``.
    The suite meets it as follows: after a failed checkpoint read, tensorstore's own threads call into orbax's
    closed event loop; pytest's unraisable-exception hook formats each error in that thread, and the traceback's
    caret anchors are found with ``ast.parse``, while the main thread's tyro reads a config class's docstrings
    with ``inspect.getsource``, which parses too (tyro's cache does not help: under pytest it recomputes one
    cached entry in ten to check itself). CI failed this way twice in ``test_resume.py``. A user's CLI parses on
    the main thread with no such hook, and is not exposed."""
    import ast
    import threading

    lock = threading.RLock()  # re-entrant: a finalizer run inside one parse may parse again on the same thread
    parse = ast.parse

    def serialised_parse(*args, **kwargs):
        with lock:
            return parse(*args, **kwargs)

    ast.parse = serialised_parse


_serialise_ast_parse()


PIPELINES = "test_paper.py::test_pipeline_at_toy_size"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    # pytest-xdist hands out the groups with the most tests first: each pipeline joins its env's module (many
    # tests), so that the three long pipelines start early, on either worker, and run first within their group.
    for item in items:
        group = item.nodeid.split("::")[0]
        if PIPELINES in item.nodeid:
            group = f"tests/test_{item.callspec.params['env_name']}.py"
        item.add_marker(pytest.mark.xdist_group(group))
    items.sort(key=lambda item: PIPELINES not in item.nodeid)  # stable
