"""The host process's memory allocator: the project's commands run with glibc's transparent huge pages.

XLA on the CPU allocates each call's large temporaries afresh, and glibc serves them with a new ``mmap`` that the
kernel fills 4 KiB page by page: about 32,000 minor page faults per call of the Nature CNN's gradient at batch
384. With ``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` glibc asks for transparent huge pages on those mappings
(``madvise``), the faults fall to a few hundred, and the CNN's forward + backward runs 1.65x faster; memory still
goes back to the OS (``docs/performance.md`` has the measurements, ``docs/traps.md`` the alternatives weighed). The
tunable is read when a process starts, so a command started without it starts again with it:

- :func:`restart_with_hugepages` (called where a command starts, ``learn.cli.start_command``, which ``run_cli``
  calls first) replaces the process by the same command line with the tunable set, once, and only when the process
  was started as ``python -m <one of their modules>``. Importing a module never restarts anything (a notebook,
  pytest, a user's script); the price is that a restarted command imports its modules twice (about 2 s).
  ``C2A_HUGEPAGES=0`` keeps the default allocator; a ``GLIBC_TUNABLES`` that already names
  ``glibc.malloc.hugetlb`` is left as it is.
- :func:`allocator` says which allocator this process runs with; every benchmark writes it into its JSON.

Only glibc 2.35 or later on Linux with transparent huge pages enabled (``always`` or ``madvise``) has the tunable;
elsewhere nothing changes. Results do not depend on it: the allocator changes where buffers live, not their
contents.
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

TUNABLE = "glibc.malloc.hugetlb"
SETTING = f"{TUNABLE}=1"
PACKAGES = ("learn", "eval", "bench")
"""Packages whose ``python -m`` modules are the project's commands."""
THP_FILE = Path("/sys/kernel/mm/transparent_hugepage/enabled")


def hugepages_supported(libc: tuple[str, str] | None = None, thp_mode: str | None = None) -> bool:
    """Whether this host has glibc's huge-page tunable (glibc >= 2.35 on Linux) and transparent huge pages the
    allocator may ask for (``libc``: ``platform.libc_ver()``; ``thp_mode``: the kernel's setting, read from
    ``/sys`` when ``None``)."""
    if not sys.platform.startswith("linux"):
        return False
    name, version = libc if libc is not None else platform.libc_ver()
    if name != "glibc":
        return False
    try:
        major, minor = (int(part) for part in version.split(".")[:2])
    except ValueError:
        return False
    if (major, minor) < (2, 35):
        return False
    if thp_mode is None:
        try:
            thp_mode = THP_FILE.read_text()
        except OSError:
            return False
    return "[always]" in thp_mode or "[madvise]" in thp_mode


def command_module(orig_argv: list[str]) -> str | None:
    """The module of a ``python [options] -m <module> ...`` command line (``sys.orig_argv``), else ``None``."""
    i = 1
    while i < len(orig_argv) - 1:
        arg = orig_argv[i]
        if arg == "-m":
            return orig_argv[i + 1]
        if not arg.startswith("-") or arg == "-c":
            return None  # a script or a -c program: what follows is its own
        i += 2 if arg in ("-X", "-W") else 1  # the options that take a value
    return None


def restart_environ(orig_argv: list[str], environ: dict[str, str], supported: bool) -> dict[str, str] | None:
    """The environment to start the command ``orig_argv`` again with, or ``None`` to keep this process: ``None``
    unless it is a ``python -m`` command of :data:`PACKAGES`, the host :func:`hugepages_supported`, and neither
    ``C2A_HUGEPAGES=0`` nor a ``GLIBC_TUNABLES`` naming the tunable already decides."""
    module = command_module(orig_argv)
    if module is None or module.split(".")[0] not in PACKAGES or not supported:
        return None
    if environ.get("C2A_HUGEPAGES", "1") == "0":
        return None
    tunables = environ.get("GLIBC_TUNABLES", "")
    if TUNABLE in tunables:
        return None
    return {**environ, "GLIBC_TUNABLES": f"{tunables}:{SETTING}" if tunables else SETTING}


def restart_with_hugepages() -> None:
    """Start this ``python -m`` command again with glibc's huge pages where :func:`restart_environ` says so (the
    process is replaced: ``os.execve`` with the same interpreter and command line); otherwise return."""
    environ = restart_environ(list(sys.orig_argv), dict(os.environ), hugepages_supported())
    if environ is None:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, list(sys.orig_argv), environ)


def allocator() -> str:
    """This process's allocator as a benchmark records it: ``glibc.malloc.hugetlb=<value>`` where the tunable is
    set, else ``default``."""
    for item in os.environ.get("GLIBC_TUNABLES", "").split(":"):
        if item.startswith(TUNABLE + "="):
            return item
    return "default"
