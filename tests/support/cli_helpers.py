"""Run the `posegrasp` CLI as a subprocess from the repository root (for the bench smoke tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_posegrasp(*args: str, timeout_s: float) -> subprocess.CompletedProcess:
    """``python -m tools.cli ARGS`` with captured text output; raises TimeoutExpired."""
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
