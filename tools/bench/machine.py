"""The machine a benchmark ran on (every bench writes it into its JSON)."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["machine_info"]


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
    }
