"""`posegrasp up` stops every process it started: on Ctrl-C and when one of them dies."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pytest

from runtime.ports import free_port

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.integration


def _nodes(port: int) -> dict[str, psutil.Process]:
    out = {}
    for p in psutil.process_iter(["cmdline"]):
        try:
            cmd = p.info["cmdline"] or []
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        line = " ".join(cmd)
        if "tools.cli" in line and f"127.0.0.1:{port}" in line:
            name = cmd[cmd.index("tools.cli") + 1] if "tools.cli" in cmd else "?"
            out[name] = p
    return out


class _Up:
    """A launcher run whose stdout lines are read on a thread."""

    def __init__(self, *extra: str):
        self.port = free_port()
        self.run_dir = tempfile.mkdtemp(prefix="posegrasp-test-run-")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "up",
                "--port",
                str(self.port),
                "--timeout-s",
                "200",
                "--run-dir",
                self.run_dir,
                *extra,
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for ln in self.proc.stdout:
            self.all.append(ln.rstrip("\n"))
            self.lines.put(ln)

    def wait_for(self, text: str, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                if text in self.lines.get(timeout=0.5):
                    return
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
        raise AssertionError(f"{text!r} not seen; last lines:\n" + "\n".join(self.all[-30:]))

    def finish(self, timeout_s: float) -> dict:
        self.proc.wait(timeout_s)
        time.sleep(0.3)
        return json.loads([ln for ln in self.all if ln.strip()][-1])

    def cleanup(self):
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        for p in _nodes(self.port).values():
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass


def test_ctrl_c_stops_everything():
    up = _Up()
    try:
        up.wait_for("all processes up", 120)
        assert set(_nodes(up.port)) == {"sim", "frontend", "backend", "executor"}
        up.proc.send_signal(signal.SIGINT)
        summary = up.finish(60)
        assert up.proc.returncode == 130
        assert summary["result"] == "interrupted"
        assert _nodes(up.port) == {}
    finally:
        up.cleanup()


def test_a_dying_node_stops_the_run():
    up = _Up()
    try:
        up.wait_for("all processes up", 120)
        _nodes(up.port)["frontend"].kill()
        summary = up.finish(60)
        assert up.proc.returncode == 1
        assert summary["result"] == "error"
        assert "frontend" in summary["reason"]
        assert _nodes(up.port) == {}
    finally:
        up.cleanup()


def test_a_hung_node_loses_liveliness_and_the_run_stops_after_the_grace():
    up = _Up("--liveliness-grace-s", "2")
    try:
        up.wait_for("all processes up", 120)
        t0 = time.monotonic()
        os.kill(_nodes(up.port)["backend"].pid, signal.SIGSTOP)  # alive but unresponsive
        up.wait_for("liveliness of backend lost", 30)
        summary = up.finish(60)
        assert up.proc.returncode == 1
        assert summary["result"] == "error" and "liveliness lost: backend" in summary["reason"]
        assert time.monotonic() - t0 >= 2.0  # not before the grace period
        assert _nodes(up.port) == {}
    finally:
        up.cleanup()
