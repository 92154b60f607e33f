"""``python -m bench``: the benchmark commands, each with what it measures (its docstring's opening words), and
the allocator this process runs with (``learn/host.py``; every benchmark records it in its JSON)."""

from __future__ import annotations

import ast
from pathlib import Path

from learn.cli import start_command
from learn.host import allocator

COMMANDS = ("cnn", "crl", "envs", "goal_model")
"""The benchmark modules with a command line (``bench/maze.py`` and ``bench/fetchpush.py`` run under ``bench.envs``)."""


def main() -> None:
    """Print each benchmark command and this process's allocator."""
    start_command()  # a command starts here (learn/cli.py)
    for name in COMMANDS:
        doc = ast.get_docstring(ast.parse((Path(__file__).parent / f"{name}.py").read_text())) or ""
        what = doc.split(": ``python -m")[0].strip()  # the docstring's own first words, without its usage
        print(f"python -m bench.{name:<11} {what}")
    print(f"allocator: {allocator()}")


if __name__ == "__main__":
    main()
