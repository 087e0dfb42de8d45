"""Time to recover after a kill, for ``posegrasp bench backend`` and the crash tests.

A crash-safe observation log (:mod:`estimator.backend.obs_log`) of a synthetic stream is replayed in
process (read + replay) and by a freshly spawned ``posegrasp backend --obs-log-dir`` (spawn to
its first estimate).
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.obs_log import LoggedCore, ObsLogConfig, RecordType, open_log, read_log
from messages import codec, keys
from messages.objects import load_object_model
from messages.se3 import exp_se3, inv, look_at, make_T, rot_z
from messages.types import ObjectEstimate, PoseObservation, Symmetry
from runtime.node import Node
from runtime.ports import free_port
from runtime.zenoh_io import ZenohSettings

__all__ = ["replay_seconds", "time_to_recover", "write_synthetic_log"]


def write_synthetic_log(log_dir: str, n: int, seed: int = 0, object_id: str = "box_a") -> None:
    """A log of ``n`` noisy observations of a static box seen by one camera (no fsync: fast).

    Box at (0.5, 0, 0.055) m, yaw 0.3 rad, in the base frame; the camera at (1.05, 0, 0.55) m
    looks at it; noise 0.01 rad / 2 mm per axis; stamps 0.1 s apart (sim time).
    """
    rng = np.random.default_rng(seed)
    T_bo = make_T(rot_z(0.3), (0.5, 0.0, 0.055))
    T_bc = look_at((1.05, 0.0, 0.55), (0.5, 0.0, 0.05))
    L = np.diag([0.01] * 3 + [0.002] * 3)
    sym = Symmetry.of_model(load_object_model(object_id))
    writer, _ = open_log(ObsLogConfig(dir=log_dir, fsync=False), note="synthetic")
    try:
        for k in range(n):
            o = PoseObservation(
                stamp_s=0.1 * (k + 1),
                object_id=object_id,
                camera_id="front",
                T_co=inv(T_bc) @ T_bo @ exp_se3(L @ rng.standard_normal(6)),
                cov_co=L @ L,
                T_bc=T_bc,
                cov_bc=np.diag(np.full(6, 1e-8)),
                fitness=0.9,
                inlier_rmse_m=0.002,
                correspondences=900,
                points_used=1000,
                symmetry=sym,
            )
            writer.append(RecordType.OBSERVATION, codec.encode(o))
    finally:
        writer.close()


def replay_seconds(log_dir: str, cfg: BackendConfig | None = None) -> dict:
    """In-process restart cost of the log in ``log_dir``: read + check, and replay (wall s)."""
    t0 = time.perf_counter()
    s = read_log(ObsLogConfig(dir=log_dir).path)
    t1 = time.perf_counter()
    st = LoggedCore(FusionCore(cfg or BackendConfig())).replay(s.records)
    return {"observations": st.observations, "read_s": t1 - t0, "replay_s": st.seconds}


def time_to_recover(log_dir: str, timeout_s: float = 300.0) -> dict:
    """Wall s from spawning ``posegrasp backend --obs-log-dir log_dir`` to its first estimate.

    The back end publishes only once the whole log is replayed, so the first estimate marks
    the recovery; it is taken from the republication after replay or, if that was missed,
    from a query (polled every 0.2 s). Returns {"observations" (in the log), "restart_s",
    "via"}. The process is stopped (SIGTERM) afterwards; it leaves a SESSION record in the log.
    """
    n_obs = sum(r.type == RecordType.OBSERVATION for r in read_log(ObsLogConfig(dir=log_dir).path).records)
    if n_obs == 0:
        raise ValueError(f"the log in {log_dir} holds no observation: nothing would be republished")
    port = free_port()
    lock, done, how = threading.Lock(), threading.Event(), {}

    def first(via: str) -> None:
        with lock:
            if not done.is_set():
                how["via"], how["t"] = via, time.perf_counter()
                done.set()

    probe = Node("recovery_probe", ZenohSettings.loopback_listener(port))
    root = Path(__file__).resolve().parents[2]
    ep = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "tools.cli", "backend", "--obs-log-dir", log_dir]
    cmd += ["--connect", ep, "--listen", "tcp/127.0.0.1:0", "--log-level", "WARNING"]
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        probe.subscribe("estimator/estimates", ObjectEstimate, lambda _e: first("publication"))
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdin=subprocess.DEVNULL)
        try:
            deadline = t0 + timeout_s
            while not done.wait(0.2) and time.perf_counter() < deadline and proc.poll() is None:
                if probe.session.get(keys.estimate_query_key("*"), timeout_s=0.5):
                    first("query")
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
    finally:
        probe.close()
    if not done.is_set():
        raise RuntimeError(
            f"back end did not publish an estimate within {timeout_s} s (exit {proc.returncode})"
        )
    return {"observations": n_obs, "restart_s": how["t"] - t0, "via": how["via"]}
