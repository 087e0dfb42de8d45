"""Crash safety of the real back-end process: SIGKILL, restart with the same observation log.

The test process is the Zenoh listener (front end + executor stand-in); the back end runs
as ``python -m tools.cli backend --obs-log-dir DIR`` and connects to it. It is killed with
SIGKILL (once when idle, once in the middle of a burst, with a torn record appended as a
write cut short would leave it) and restarted on the same log: it must answer the same
estimate through the queryable and its republication, with every acknowledged
observation (one that came back in an estimate's count) fused. Processes are killed also
when the test fails.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from estimator.backend.config import BackendConfig
from estimator.backend.core import FusionCore
from estimator.backend.obs_log import (
    LoggedCore,
    ObsLogConfig,
    RecordType,
    decode_observation,
    encode_record,
    read_log,
)
from messages import codec
from messages.types import ObjectEstimate
from tests.support.backend_driver import PROBE, T_BO_MOVED, Driver, query, status
from tests.support.observation_stream import OBJ, observation
from tests.support.zenoh_helpers import free_port, open_nodes, publish_until, wait_for
from tools.bench.recovery import replay_seconds, time_to_recover, write_synthetic_log

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 30.0  # wall s for a back-end process to import, replay and answer


@contextlib.contextmanager
def backend_process(tmp_path: Path, port: int, log_dir: Path, tag: str) -> Iterator[subprocess.Popen]:
    """The back end as its own process (output in tmp_path/backend-<tag>.out); always killed."""
    cfg = tmp_path / "backend.toml"
    cfg.write_text("[backend.advanced]\nrepublish_period_s = 0.0\n")
    ep = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-u", "-m", "tools.cli", "backend", "--config", str(cfg)]
    cmd += ["--obs-log-dir", str(log_dir), "--connect", ep, "--listen", "tcp/127.0.0.1:0"]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(tmp_path / f"backend-{tag}.out", "wb") as out:
        p = subprocess.Popen(
            cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
    try:
        yield p
    finally:
        if p.poll() is None:
            p.kill()
        p.wait(10)


def output(tmp_path: Path, tag: str) -> str:
    return (tmp_path / f"backend-{tag}.out").read_text(errors="replace")


def sigkill(p: subprocess.Popen) -> None:
    os.kill(p.pid, signal.SIGKILL)
    assert p.wait(10) == -signal.SIGKILL


def n_estimates(d: Driver, since: int) -> int:
    """Estimates of OBJ received since index ``since`` of everything received."""
    return sum(e.object_id == OBJ for e in d.estimates.snapshot()[since:])


def answer(node, object_id: str) -> ObjectEstimate:
    got: list[ObjectEstimate] = []

    def ask() -> bool:
        got[:] = query(node, object_id)
        return len(got) == 1

    assert wait_for(ask, timeout_s=START_TIMEOUT_S, poll_s=0.1), "restarted back end did not answer the query"
    return got[0]


def assert_same(a: ObjectEstimate, b: ObjectEstimate) -> None:
    assert (a.object_id, a.epoch, a.observations_fused, a.observations_rejected) == (
        b.object_id,
        b.epoch,
        b.observations_fused,
        b.observations_rejected,
    )
    assert a.stamp_s == pytest.approx(b.stamp_s, abs=1e-9)
    np.testing.assert_allclose(a.T_bo, b.T_bo, atol=1e-9, rtol=0)
    np.testing.assert_allclose(a.cov_bo, b.cov_bo, atol=1e-15, rtol=1e-9)
    assert a.symmetry.kind == b.symmetry.kind and len(a.symmetry.transforms) == len(b.symmetry.transforms)


def replay_offline(log_dir: Path, n_obj: int | None = None) -> tuple[FusionCore, list]:
    """A fresh core fed the log as it is on disk, up to the ``n_obj``-th observation of OBJ
    (default: all); returns (core, logged observations in order)."""
    recs = read_log(ObsLogConfig(dir=str(log_dir)).path)
    assert recs.damage == "", recs.reason
    if n_obj is not None:
        obj_ends = [
            i
            for i, r in enumerate(recs.records)
            if r.type == RecordType.OBSERVATION and decode_observation(r.payload).object_id == OBJ
        ]
        recs = dataclasses.replace(recs, records=recs.records[: obj_ends[n_obj - 1] + 1])
    lc = LoggedCore(FusionCore(BackendConfig()))
    lc.replay(recs.records)
    return lc.core, [decode_observation(r.payload) for r in recs.records if r.type == RecordType.OBSERVATION]


def newest(d: Driver) -> ObjectEstimate:
    return d.of(OBJ)[-1]


def wait_moving_logged(log_dir: Path, n: int) -> bool:
    """Whether the log holds ``n`` SET_MOVING records (the executor state was applied)."""
    s = read_log(ObsLogConfig(dir=str(log_dir)).path)
    return sum(r.type == RecordType.SET_MOVING for r in s.records) >= n


def test_killed_back_end_restarts_from_its_log_with_the_same_estimate(tmp_path):
    """Acknowledged = the back end published an estimate after it (one per observation of an
    object that has an estimate; publications arrive in order): counted per run."""
    rng = np.random.default_rng(21)
    port, log_dir = free_port(), tmp_path / "obslog"
    with open_nodes("driver", port=port) as (drv,):
        d = Driver(drv)
        # ---- run 1: observations, then the executor lifts the box; killed while it is carried
        with backend_process(tmp_path, port, log_dir, "1") as p1:
            assert publish_until(
                lambda: d.obs.put(observation(rng, 0.0, object_id=PROBE)),
                lambda: len(d.of(PROBE)) > 0,
                timeout_s=START_TIMEOUT_S,
                period_s=0.2,
            ), output(tmp_path, "1")
            for k in range(15):
                d.obs.put(observation(rng, 0.1 * (k + 1)))
            assert wait_for(lambda: n_estimates(d, 0) == 15), output(tmp_path, "1")
            assert publish_until(
                lambda: d.status.put(status(1.6, "lifting")), lambda: wait_moving_logged(log_dir, 1)
            )
            d.obs.put(observation(rng, 1.7, T_BO_MOVED))  # carried: rejected
            assert wait_for(lambda: n_estimates(d, 0) == 16)
            before = newest(d)
            assert (before.epoch, before.observations_fused, before.observations_rejected) == (0, 15, 1)
            sigkill(p1)
        acked = n_estimates(d, 0)
        i2 = len(d.estimates)
        # ---- run 2: the same estimate from the republication after replay and from the queryable
        with backend_process(tmp_path, port, log_dir, "2") as p2:
            after = answer(drv, OBJ)
            assert_same(after, before)
            assert "replayed" in output(tmp_path, "2")
            assert wait_for(lambda: n_estimates(d, i2) == 1)  # republished before anything new came
            assert_same(newest(d), before)
            # The executor state survived: the box is still being carried, then put down.
            d.obs.put(observation(rng, 1.8, T_BO_MOVED))
            assert wait_for(lambda: n_estimates(d, i2) == 2)
            assert newest(d).observations_rejected == 2
            assert publish_until(
                lambda: d.status.put(status(2.0, "idle")), lambda: wait_moving_logged(log_dir, 2)
            )
            for k in range(8):
                d.obs.put(observation(rng, 2.0 + 0.1 * k, T_BO_MOVED))
            assert wait_for(lambda: n_estimates(d, i2) == 10), output(tmp_path, "2")
            assert (newest(d).epoch, newest(d).observations_fused) == (1, 8)
            # ---- killed in the middle of a burst
            burst = [observation(rng, 3.0 + 0.01 * k, T_BO_MOVED) for k in range(300)]
            sender = threading.Thread(target=lambda: [d.obs.put(o) for o in burst], daemon=True)
            sender.start()
            assert wait_for(lambda: n_estimates(d, i2) >= 10 + 40, timeout_s=20.0)
            sigkill(p2)
            sender.join(20.0)
        acked += n_estimates(d, i2) - 1
        last_ack = newest(d)
        assert acked < 16 + 9 + len(burst), "the kill came after the burst: nothing was in flight"
        # A write cut short by the kill (or a power loss) leaves a torn record at the tail.
        torn = encode_record(RecordType.OBSERVATION, codec.encode(burst[-1]))[:37]
        with open(log_dir / "backend.obslog", "ab") as f:
            f.write(torn)
        # ---- run 3: the torn record is cut away, every acknowledged observation is fused, and
        # the estimate is what a fresh core makes of the log.
        i3 = len(d.estimates)
        with backend_process(tmp_path, port, log_dir, "3"):
            again = answer(drv, OBJ)
            assert "torn last record" in output(tmp_path, "3")
            assert wait_for(lambda: n_estimates(d, i3) == 1)  # the republication after replay
            assert_same(newest(d), again)
            core, logged = replay_offline(log_dir)
            logged_obj = [o.stamp_s for o in logged if o.object_id == OBJ]
            assert len(logged_obj) >= acked  # nothing acknowledged is lost
            sent = [0.1 * (k + 1) for k in range(15)] + [1.7, 1.8] + [2.0 + 0.1 * k for k in range(8)]
            sent += [o.stamp_s for o in burst]
            np.testing.assert_allclose(logged_obj, sent[: len(logged_obj)])  # in order, no gaps
            offline = core.estimate(OBJ)
            assert (again.observations_fused, again.observations_rejected, again.epoch) == (
                offline.fused,
                offline.rejected,
                offline.epoch,
            )
            assert again.stamp_s == pytest.approx(offline.stamp_s, abs=1e-9)
            np.testing.assert_allclose(again.T_bo, offline.T_bo, atol=1e-9, rtol=0)
            np.testing.assert_allclose(again.cov_bo, offline.cov_bo, atol=1e-15, rtol=1e-9)
            # The last acknowledged estimate is exactly the logged state after that many observations.
            at_ack = replay_offline(log_dir, acked)[0].estimate(OBJ)
            assert (last_ack.epoch, last_ack.observations_fused, last_ack.observations_rejected) == (
                at_ack.epoch,
                at_ack.fused,
                at_ack.rejected,
            )
            np.testing.assert_allclose(last_ack.T_bo, at_ack.T_bo, atol=1e-9, rtol=0)
            np.testing.assert_allclose(last_ack.cov_bo, at_ack.cov_bo, atol=1e-15, rtol=1e-9)
            assert {e.object_id for e in query(drv, "*")} == {OBJ, PROBE}
            print(f"acknowledged {acked}, logged {len(logged_obj)} observations of {OBJ} at the burst kill")


def test_back_end_refuses_a_file_that_is_not_its_log(tmp_path):
    log_dir = tmp_path / "obslog"
    log_dir.mkdir()
    (log_dir / "backend.obslog").write_bytes(b"something else entirely")
    with backend_process(tmp_path, free_port(), log_dir, "x") as p:
        assert p.wait(START_TIMEOUT_S) == 2
    assert "not an observation log" in output(tmp_path, "x")
    assert (log_dir / "backend.obslog").read_bytes() == b"something else entirely"


def test_time_to_recover_measures_a_restart_on_a_synthetic_log(tmp_path):
    log_dir = str(tmp_path / "obslog")
    write_synthetic_log(log_dir, 30)
    r = replay_seconds(log_dir)
    assert r["observations"] == 30 and r["read_s"] >= 0 and r["replay_s"] > 0
    t = time_to_recover(log_dir, timeout_s=START_TIMEOUT_S)
    assert t["observations"] == 30 and t["restart_s"] > 0 and t["via"] in ("publication", "query")
    s = read_log(ObsLogConfig(dir=log_dir).path)
    assert s.damage == "" and [r.type for r in s.records].count(RecordType.SESSION) == 2
