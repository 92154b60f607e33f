"""The host allocator (``learn/host.py``): which commands start again with glibc's huge pages, and that they do."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from learn import host

PY = "/usr/bin/python3"


@pytest.mark.parametrize(
    ("argv", "module"),
    [
        ([PY, "-m", "eval.paper", "--env", "maze"], "eval.paper"),
        ([PY, "-u", "-X", "dev", "-m", "bench.crl"], "bench.crl"),
        ([PY, "-W", "ignore", "-m", "learn.crl.train", "-m", "x"], "learn.crl.train"),
        ([PY, "script.py", "-m", "eval.paper"], None),  # a script's own arguments
        ([PY, "-c", "import x", "-m", "eval.paper"], None),
        ([PY, "-m"], None),
        ([PY], None),
    ],
)
def test_command_module_reads_python_dash_m(argv, module):
    assert host.command_module(argv) == module


def test_restart_environ_only_for_project_commands():
    argv = [PY, "-m", "eval.paper", "--env", "maze"]
    env = {"HOME": "/root"}
    assert host.restart_environ(argv, env, True) == {"HOME": "/root", "GLIBC_TUNABLES": "glibc.malloc.hugetlb=1"}
    # other tunables are kept, in front
    got = host.restart_environ(argv, {"GLIBC_TUNABLES": "glibc.malloc.arena_max=2"}, True)
    assert got["GLIBC_TUNABLES"] == "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1"
    # never: another program, a library import, an unsupported host, an opt-out, the tunable already chosen
    assert host.restart_environ([PY, "-m", "pytest", "tests"], env, True) is None
    assert host.restart_environ([PY, "-m", "ipykernel_launcher"], env, True) is None
    assert host.restart_environ([PY, "train.py"], env, True) is None
    assert host.restart_environ(argv, env, False) is None
    assert host.restart_environ(argv, {"C2A_HUGEPAGES": "0"}, True) is None
    assert host.restart_environ(argv, {"GLIBC_TUNABLES": "glibc.malloc.hugetlb=0"}, True) is None
    # the restarted process's environment restarts nothing again (no loop)
    again = host.restart_environ(argv, env, True)
    assert host.restart_environ(argv, again, True) is None


def test_hugepages_supported_needs_linux_glibc_235_and_thp(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    madvise = "always [madvise] never\n"
    assert host.hugepages_supported(("glibc", "2.36"), madvise)
    assert host.hugepages_supported(("glibc", "2.35"), "[always] madvise never\n")
    assert not host.hugepages_supported(("glibc", "2.34"), madvise)
    assert not host.hugepages_supported(("glibc", "2.36"), "always madvise [never]\n")
    assert not host.hugepages_supported(("", ""), madvise)  # musl, or an unknown libc
    assert not host.hugepages_supported(("glibc", "unknown"), madvise)
    monkeypatch.setattr(sys, "platform", "darwin")
    assert not host.hugepages_supported(("glibc", "2.36"), madvise)


def test_allocator_names_the_tunable(monkeypatch):
    monkeypatch.delenv("GLIBC_TUNABLES", raising=False)
    assert host.allocator() == "default"
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.arena_max=2:glibc.malloc.hugetlb=1")
    assert host.allocator() == "glibc.malloc.hugetlb=1"
    monkeypatch.setenv("GLIBC_TUNABLES", "glibc.malloc.arena_max=2")
    assert host.allocator() == "default"


def _bench_allocator(**env) -> str:
    """The allocator line that ``python -m bench`` prints when started with ``env`` (no GLIBC_TUNABLES)."""
    base = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", "C2A_HUGEPAGES")}
    out = subprocess.run([sys.executable, "-m", "bench"], env={**base, **env}, capture_output=True, text=True,
                         check=True, timeout=120).stdout  # fmt: skip
    assert out.splitlines()[0].startswith("python -m bench.cnn")
    return out.strip().splitlines()[-1]


def test_a_command_started_without_the_tunable_runs_with_it():
    expected = host.SETTING if host.hugepages_supported() else "default"
    assert _bench_allocator() == f"allocator: {expected}"
    assert _bench_allocator(C2A_HUGEPAGES="0") == "allocator: default"


def test_the_restart_happens_where_a_command_starts_not_at_import(monkeypatch):
    """``import learn`` (``eval``, ``bench``) restarts nothing, even in a ``python -m`` command of the project;
    ``learn.cli.run_cli`` asks for the restart before the command's work."""
    import importlib

    import bench
    import eval as eval_package
    import learn
    from learn import cli

    calls = []
    monkeypatch.setattr(sys, "orig_argv", [PY, "-m", "eval.paper"])
    monkeypatch.setattr(host, "restart_with_hugepages", lambda: calls.append("restart"))
    monkeypatch.setattr(cli, "restart_with_hugepages", lambda: calls.append("restart"))
    for package in (learn, eval_package, bench):
        importlib.reload(package)
    assert calls == []
    assert cli.run_cli(lambda: calls.append("work") or 7) == 7
    assert calls == ["restart", "work"]
