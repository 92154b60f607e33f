"""Peer systems ("anchors") run in virtual environments of their own, made on first use."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def tail(text: str, n: int = 400) -> str:
    """The last ``n`` characters of ``text`` on one line (for error messages)."""
    return " ".join(text.strip().split())[-n:]


def ensure_anchor_venv(venv: Path, packages: tuple[str, ...] | list[str]) -> tuple[Path | None, str]:
    """The python of the anchor venv ``venv`` with ``packages``, created on first use; ``(None, reason)`` on
    failure."""
    python = venv / "bin" / "python"
    stamp = venv / ".installed"
    if python.exists() and stamp.exists():
        return python, "ok"
    try:
        if not python.exists():
            subprocess.run(
                [sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True, timeout=300
            )
        proc = subprocess.run(
            [str(python), "-m", "pip", "install", "-q", *packages],
            capture_output=True,
            text=True,
            timeout=1800,
        )
    except (OSError, subprocess.SubprocessError) as err:
        return None, f"could not create {venv}: {err}"
    if proc.returncode != 0:
        return None, f"pip install {' '.join(packages)} failed: {tail(proc.stderr)}"
    stamp.write_text(" ".join(packages) + "\n")
    return python, "ok"
