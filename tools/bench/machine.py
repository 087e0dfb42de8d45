"""The machine a benchmark ran on (every bench writes it into its JSON)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

__all__ = ["code_version", "machine_info"]

_REPO = Path(__file__).resolve().parents[2]


def code_version(repo: Path = _REPO) -> dict:
    """The commit of the code that ran (``git rev-parse HEAD`` of the checkout this module is
    in) and whether the tracked files differ from it; ``None`` for both outside a git checkout."""

    def git(*a: str) -> str | None:
        try:
            r = subprocess.run(["git", "-C", str(repo), *a], capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return r.stdout if r.returncode == 0 else None

    head = git("rev-parse", "HEAD")
    if head is None:
        return {"commit": None, "tree_dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": head.strip(), "tree_dirty": None if status is None else bool(status.strip())}


def machine_info() -> dict:
    cpu = ""
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                cpu = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpus": os.cpu_count(),
        "cpu": cpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
        **code_version(),
    }
