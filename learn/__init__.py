"""The learners: goal spaces (``learn.goals``) and contrastive RL (``learn.crl``).

Importing this package before jax starts its backend raises XLA's CPU collective timeout: XLA aborts a program
whose host devices do not all reach a collective within 40 s, and on a loaded 2-core machine with two host
devices one device's thread was starved that long (a CRL run with ``--devices 2`` aborted in the test suite);
here it is 600 s. A value already in ``XLA_FLAGS`` is kept.
"""

import os

_COLLECTIVE_TIMEOUT = "--xla_cpu_collective_call_terminate_timeout_seconds"
if _COLLECTIVE_TIMEOUT not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_COLLECTIVE_TIMEOUT}=600".strip()
