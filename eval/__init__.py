# A `python -m` command of this package starts again with glibc's huge pages: importing `learn` does it
# (learn/__init__.py, learn/host.py: PACKAGES), before any module of this package imports jax; imports do not.
import learn  # noqa: F401
