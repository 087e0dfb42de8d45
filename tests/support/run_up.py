"""``posegrasp up`` as a subprocess on a TOML, for the end-to-end tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from runtime.ports import free_port

__all__ = ["run_up"]

ROOT = Path(__file__).resolve().parents[2]


def run_up(tmp_path: Path, toml: str, base: str | None = "default") -> dict:
    """`posegrasp up` on ``toml`` (with ``base`` scenario first: then ``toml`` is the body of
    its [executor] table); the launcher's JSON summary plus ``_log`` (its last lines)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = tmp_path / "cfg.toml"
    text = (
        toml if base is None else (ROOT / "scenarios" / f"{base}.toml").read_text() + "\n[executor]\n" + toml
    )
    cfg.write_text(text)
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "up", "--config", str(cfg), "--port", str(port), "--quiet"]
        + ["--run-dir", str(tmp_path / "run")]
        + ["--timeout-s", "150"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=200)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    # with --quiet only progress lines are streamed: the processes' own logs are in the run folder
    tails = []
    for f in sorted((tmp_path / "run" / "logs").glob("*.log")):
        tail = f.read_text(errors="replace").splitlines()[-15:]
        tails.append(f"--- {f.name} (last {len(tail)} lines)\n" + "\n".join(tail))
    return json.loads(lines[-1]) | {"_log": "\n".join(lines[-30:] + tails)}
