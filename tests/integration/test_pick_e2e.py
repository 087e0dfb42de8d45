"""End to end: `posegrasp up` spawns the four real processes and picks the box.

The test watches the run through its own Zenoh subscriber on loopback (it may read
sim/truth: it is a test) and checks that observations and estimates arrive and
decode, that the fused estimate before the grasp is within 1 cm / 5 deg of truth,
that the box was lifted and ends at the place position, and that no process is left behind.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from grasp_executor.config import ExecutorConfig
from messages.objects import load_object_model
from messages.se3 import pose_error
from messages.types import ExecutorStatus, ObjectEstimate, ObjectPoses, PoseObservation
from runtime.node import Node
from runtime.ports import free_port
from runtime.zenoh_io import ZenohSettings

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.integration

RUN_TIMEOUT_S = 270.0


def _children_with(port: int) -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            cmd = " ".join(p.info["cmdline"] or [])
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        if f"127.0.0.1:{port}" in cmd and "tools.cli" in cmd:
            out.append(p)
    return out


def _kill_all(proc: subprocess.Popen, port: int) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    for p in _children_with(port):
        try:
            p.kill()
        except psutil.NoSuchProcess:
            pass


class _Recorder:
    def __init__(self):
        self.lock = threading.Lock()
        self.obs: list[PoseObservation] = []
        self.est: list[ObjectEstimate] = []
        self.truth: list[ObjectPoses] = []
        self.status: list[ExecutorStatus] = []

    def add(self, name):
        def f(o):
            with self.lock:
                getattr(self, name).append(o)

        return f


@pytest.mark.parametrize("scenario", ["default", "clutter5"])
def test_up_picks_the_box(tmp_path, scenario):
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "up",
            "--scenario",
            scenario,
            "--port",
            str(port),
            "--quiet",
            "--timeout-s",
            str(RUN_TIMEOUT_S - 30),
            "--run-dir",
            str(tmp_path / "run"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    rec = _Recorder()
    node = None
    try:
        # our own observer: a peer connecting to the simulator's listener
        node = Node("test_observer", ZenohSettings.loopback_peer(port))
        node.subscribe("estimator/observations", PoseObservation, rec.add("obs"))
        node.subscribe("estimator/estimates", ObjectEstimate, rec.add("est"))
        node.subscribe("sim/truth", ObjectPoses, rec.add("truth"))
        node.subscribe("executor/status", ExecutorStatus, rec.add("status"))
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if node is not None:
            node.close()
        _kill_all(proc, port)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    summary = json.loads(lines[-1])
    assert proc.returncode == 0, f"launcher failed: {summary}\n" + "\n".join(lines[-40:])
    assert summary["result"] == "succeeded"
    assert summary["attempts"] >= 1 and summary["duration_s"] > 0
    assert any("executor: pregrasp" in ln for ln in lines), "progress lines missing"
    # the run folder keeps every process's whole output (also with --quiet) and the summary
    run = tmp_path / "run"
    assert json.loads((run / "summary.json").read_text()) == summary
    logs = {f.stem: f.read_text() for f in (run / "logs").glob("*.log")}
    assert {"sim", "backend", "frontend_fixed", "executor"} <= set(logs), sorted(logs)
    assert "state succeeded" in logs["executor"] and "observation #1 of box_a" in logs["frontend_fixed"]

    # (a) observations and estimates arrived and decoded (decode validates)
    assert len(rec.obs) >= 3 and len(rec.est) >= 3
    assert node.counters.get("rejected/estimator/observations", 0) == 0
    assert node.counters.get("rejected/estimator/estimates", 0) == 0

    # (b) the estimate the grasp was planned on is within 1 cm / 5 deg of truth
    t_pregrasp = min(s.stamp_s for s in rec.status if s.state == "pregrasp")
    before = [e for e in rec.est if e.stamp_s <= t_pregrasp and e.epoch == 0]
    assert before, "no estimate before the grasp"
    e = before[-1]
    truth = min(rec.truth, key=lambda t: abs(t.stamp_s - e.stamp_s))
    T_true = truth.T_bo[truth.object_ids.index("box_a")]
    syms = list(load_object_model("box_a").symmetries)
    err_t, err_r = pose_error(T_true, e.T_bo, syms)
    assert err_t < 0.01 and np.degrees(err_r) < 5.0, (err_t, np.degrees(err_r))
    assert e.cov_bo is not None

    # (c) the box was lifted (at least 5 cm above its resting height) and ends resting at the
    # place position (within 2 cm, at its resting height)
    i = rec.truth[0].object_ids.index("box_a")
    z0 = rec.truth[0].T_bo[i][2, 3]
    z_max = max(t.T_bo[i][2, 3] for t in rec.truth)
    assert z_max - z0 >= 0.05, (z0, z_max)
    place = np.asarray(ExecutorConfig().place_xyz_m)
    end = rec.truth[-1].T_bo[i][:3, 3]
    assert np.linalg.norm(end[:2] - place[:2]) < 0.02 and abs(end[2] - z0) < 0.01, (end, place)
    assert "placing" in summary["states"] and summary["executor_detail"]["place_error_mm"] < 20.0

    # no process left behind
    time.sleep(0.5)
    assert _children_with(port) == []
