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


def _scenario_with(tmp_path: Path, name: str, **over) -> str:
    """Scenario ``name`` written to ``tmp_path`` with its tables updated by ``over`` (one level)."""
    import tomllib

    from runtime.config import dumps_toml

    data = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())
    for table, values in over.items():
        data[table] = {**data.get(table, {}), **values}
    path = tmp_path / f"{name}.toml"
    path.write_text(dumps_toml(data))
    return str(path)


def _up(tmp_path: Path, scenario: str, port: int, timeout_s: float) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "up", "--scenario", scenario, "--port", str(port), "--quiet",
         "--timeout-s", str(timeout_s), "--run-dir", str(tmp_path / "run")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip


def _watch(proc: subprocess.Popen, port: int, subs: dict):
    """Our own observer (a peer connecting to the simulator's listener) on the topics ``subs``
    (recorder field -> message type) until the run ends; every process stopped, also on failure.
    Returns (the recorder, the closed node with its counters, the output lines, the summary)."""
    rec = _Recorder()
    node = None
    try:
        node = Node("test_observer", ZenohSettings.loopback_peer(port))
        topics = {"obs": "estimator/observations", "est": "estimator/estimates", "truth": "sim/truth"}
        topics["status"] = "executor/status"
        for field, cls in subs.items():
            node.subscribe(topics[field], cls, rec.add(field))
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if node is not None:
            node.close()
        _kill_all(proc, port)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    return rec, node, lines, json.loads(lines[-1])


@pytest.mark.parametrize("scenario", ["default", "clutter5"])
def test_up_picks_the_box(tmp_path, scenario):
    port = free_port()
    proc = _up(tmp_path, scenario, port, RUN_TIMEOUT_S - 30)
    subs = {"obs": PoseObservation, "est": ObjectEstimate, "truth": ObjectPoses, "status": ExecutorStatus}
    rec, node, lines, summary = _watch(proc, port, subs)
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
    before = [e for e in rec.est if e.object_id == "box_a" and e.stamp_s <= t_pregrasp and e.epoch == 0]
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
    if "clutter5" in scenario:  # every object estimated; the others were in the planning scene
        assert set(summary["estimates"]) >= {"box_a"} and len(summary["estimates"]) >= 4, summary["estimates"]
        assert "planning scene: " in logs["executor"] and "neighbours" in logs["executor"]
        assert summary["disturbances"] == [], summary["disturbances"]


def test_up_clears_a_table_of_two_objects(tmp_path):
    """Task "clear" over box_a and cyl_a: both picked, each set down at its own spot (within 2 cm,
    5 cm or more apart), none moved while the other was picked; the summary says so per object."""
    scenario = _scenario_with(tmp_path, "clutter5", sim={"real_time_factor": 2.0}, executor={"task": "clear"})
    import tomllib

    data = tomllib.loads(Path(scenario).read_text())
    data["scenario"]["objects"] = [
        o for o in data["scenario"]["objects"] if o["object_id"] in ("box_a", "cyl_a")
    ]
    from runtime.config import dumps_toml

    Path(scenario).write_text(dumps_toml(data))
    port = free_port()
    proc = _up(tmp_path, scenario, port, RUN_TIMEOUT_S - 30)
    rec, _, lines, summary = _watch(proc, port, {"truth": ObjectPoses})
    assert proc.returncode == 0 and summary["result"] == "succeeded", "\n".join(lines[-40:])
    objs = summary["objects"]
    assert set(objs) == {"box_a", "cyl_a"} and all(o["result"] == "placed" for o in objs.values()), objs
    assert summary["disturbances"] == [] and set(summary["estimates"]) == {"box_a", "cyl_a"}
    spots = json.loads((tmp_path / "run" / "summary.json").read_text())["executor_detail"]["place_spots"]
    end = rec.truth[-1]
    for oid in ("box_a", "cyl_a"):
        p = end.T_bo[end.object_ids.index(oid)][:2, 3]
        assert np.linalg.norm(p - np.asarray(spots[oid][:2])) < 0.02, (oid, p, spots[oid])
    assert np.linalg.norm(np.subtract(spots["box_a"][:2], spots["cyl_a"][:2])) >= 0.05
    time.sleep(0.5)
    assert _children_with(port) == []
