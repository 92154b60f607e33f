"""What every command-line entry point of the project shares: it starts with the project's allocator, refusals end
with their reason, and output folders are checked before the work.

A command starts with :func:`start_command` (:func:`run_cli` calls it first): a ``python -m`` command of the
project started without glibc's huge pages starts again with them (``learn/host.py``). Importing a module of the
project never does (a notebook, pytest or a user's script keeps its process).

A refusal is a ``ValueError`` (a bad flag, a folder that already holds a run, a checkpoint that does not fit):
:func:`run_cli` prints ``error: <reason>`` as the last line and exits with status 2, without the traceback and
without the noise that background threads of orbax and tensorstore print when the interpreter shuts down.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

from learn.host import restart_with_hugepages


def check_writable(out: Path) -> None:
    """Make the folder ``out`` and write a probe file in it, so that an unwritable output is found before the
    work; a ``ValueError`` naming the folder otherwise."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"cannot write into the output folder {out}: {e.strerror or e}") from e


def check_writable_file(path: Path) -> None:
    """:func:`check_writable` for the folder of the file ``path``."""
    check_writable(Path(path).parent)


def start_command() -> None:
    """Where a command starts, before its work: a ``python -m`` command of the project starts again with glibc's
    huge pages where ``learn.host.restart_with_hugepages`` says so (the process is replaced); else nothing."""
    restart_with_hugepages()


def run_cli(main: Callable[[], object]):
    """:func:`start_command`, then run ``main()``; on a ``ValueError`` print ``error: <reason>`` to stderr as the last
    line (on one line) and exit with 2 (``C2A_TRACEBACK=1``: raise it, with its traceback)."""
    start_command()
    try:
        return main()
    except ValueError as e:
        if os.environ.get("C2A_TRACEBACK"):
            raise
        sys.stdout.flush()
        print("error: " + " ".join(str(e).split()), file=sys.stderr, flush=True)  # one line, whatever it quotes
        os._exit(2)  # skip interpreter shutdown: orbax's threads would print after the reason
