"""The simulator's driver interface over Zenoh: every command is acknowledged or rejected
with its reason, stale commands are refused, future-stamped trajectories are scheduled,
stop holds the arm, and joint states come at >= 100 Hz of sim time."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from messages import codec, keys
from messages.attachment import encode_attachment
from messages.camera_model import CameraConfig, DepthNoiseConfig
from messages.hardware import PANDA_READY_Q_RAD
from messages.robot import PANDA_ARM_JOINTS
from messages.scenario import ScenarioConfig
from messages.types import (
    Clock,
    CommandStatus,
    GripperCommand,
    GripperState,
    JointState,
    JointTrajectory,
    ObjectPoses,
    RobotStop,
)
from tests.support.configs import sim_config
from tests.support.zenoh_helpers import Collector, open_nodes, wait_for

pytestmark = pytest.mark.integration
HOME = np.array(PANDA_READY_Q_RAD)
FINAL = {"rejected", "succeeded", "aborted"}


@pytest.fixture(scope="module")
def sim():
    """The real sim node (robot_sim.node.run) in a thread, plus a client node."""
    from robot_sim import node as sim_node

    cfg = sim_config(
        real_time_factor=2.0, cameras=(CameraConfig(rate_hz=1.0, noise=DepthNoiseConfig.perfect()),)
    )
    with open_nodes("sim", "client") as (n_sim, client):
        t = threading.Thread(target=sim_node.run, args=(cfg, n_sim), daemon=True)
        t.start()
        status, js, clock, grip, truth = Collector(), Collector(), Collector(), Collector(), Collector()
        client.subscribe("robot/command_status", CommandStatus, status)
        client.subscribe("robot/joint_states", JointState, js)
        client.subscribe("robot/gripper/state", GripperState, grip)
        client.subscribe("sim/truth", ObjectPoses, truth)
        client.subscribe("clock", Clock, clock)
        assert clock.wait_count(5, timeout_s=60), "sim did not start"
        pubs = {
            "traj": client.publisher("robot/joint_trajectory", JointTrajectory),
            "grip": client.publisher("robot/gripper/command", GripperCommand),
            "stop": client.publisher("robot/stop", RobotStop),
        }
        yield {
            "client": client,
            "status": status,
            "js": js,
            "clock": clock,
            "gstate": grip,
            "truth": truth,
            **pubs,
            "node": n_sim,
        }
        n_sim.stop.set()
        t.join(30)


def _now(sim) -> float:
    return sim["clock"].snapshot()[-1].stamp_s


def _states(sim, command: str, seq: int, timeout_s: float = 30.0) -> list[CommandStatus]:
    def done():
        return any(
            s.command == command and s.command_seq == seq and s.state in FINAL
            for s in sim["status"].snapshot()
        )

    assert wait_for(done, timeout_s=timeout_s), f"no final status for {command} #{seq}"
    return [s for s in sim["status"].snapshot() if s.command == command and s.command_seq == seq]


def _traj(sim, P, t, stamp=None, names=PANDA_ARM_JOINTS) -> int:
    stamp = _now(sim) if stamp is None else stamp
    return sim["traj"].put(JointTrajectory(stamp, tuple(names), np.atleast_2d(P), np.asarray(t, float)))


def test_valid_trajectory_is_accepted_then_succeeds(sim):
    q = HOME.copy()
    q[0] += 0.2
    st = _states(sim, "trajectory", _traj(sim, [HOME, q], [0.0, 1.0]))
    assert [s.state for s in st] == ["accepted", "succeeded"]
    q_now = sim["js"].snapshot()[-1].position[:7]
    np.testing.assert_allclose(q_now, q, atol=0.02)
    back = _states(sim, "trajectory", _traj(sim, [q, HOME], [0.0, 1.0]))
    assert back[-1].state == "succeeded"


@pytest.mark.parametrize(
    "case, match",
    [
        ("limits", "limit"),
        ("too_fast", "too fast"),
        ("names", "joint"),
        ("start_far", "start"),
    ],
)
def test_invalid_trajectories_are_rejected_with_reason(sim, case, match):
    q = HOME.copy()
    names = PANDA_ARM_JOINTS
    P, t = [HOME, q], [0.0, 1.0]
    if case == "limits":
        q[3] = 0.5  # joint 4 upper limit is 0
    elif case == "too_fast":
        q[0] += 2.0
        t = [0.0, 0.1]
    elif case == "names":
        names = ("a", "b", "c", "d", "e", "f", "g")
    elif case == "start_far":
        P = [HOME + 0.5, HOME + 0.5]
    st = _states(sim, "trajectory", _traj(sim, P, t, names=names))
    assert [s.state for s in st] == ["rejected"]
    assert match in st[0].reason.lower(), st[0].reason


def test_malformed_trajectory_message_is_rejected_on_the_status_topic(sim):
    # garbage CDR with a valid attachment: the driver still answers, with the reason
    key = keys.key_for("robot/joint_trajectory", codec.msgtype_of(JointTrajectory))
    raw = sim["client"].session.publisher(key)
    seq = 10**6
    raw.put(b"\x00\x01garbage", encode_attachment(seq, time.time_ns(), b"\x07" * 16))
    st = _states(sim, "trajectory", seq)
    assert [s.state for s in st] == ["rejected"] and "malformed" in st[0].reason
    raw.close()


def test_stale_commands_are_rejected(sim):
    old = max(0.0, _now(sim) - 2.0)
    if old == 0.0:
        pytest.skip("sim too young for a stale stamp")
    st = _states(sim, "trajectory", _traj(sim, [HOME, HOME], [0.0, 1.0], stamp=old))
    assert st[-1].state == "rejected" and "stale" in st[-1].reason
    g = _states(sim, "gripper", sim["grip"].put(GripperCommand(old, 0.04, 20.0)))
    assert g[-1].state == "rejected" and "stale" in g[-1].reason


def test_future_stamped_trajectory_is_scheduled(sim):
    t0 = _now(sim) + 1.0
    q = HOME.copy()
    q[6] += 0.2
    seq = _traj(sim, [HOME, q], [0.0, 0.5], stamp=t0)
    st = _states(sim, "trajectory", seq)
    assert st[0].state == "accepted" and "scheduled" in st[0].reason
    assert st[-1].state == "succeeded"
    assert st[-1].stamp_s >= t0 + 0.5 - 1e-6  # it did not start before its stamp
    _states(sim, "trajectory", _traj(sim, [q, HOME], [0.0, 0.5]))


def test_stop_cancels_and_holds(sim):
    q = HOME.copy()
    q[0] += 0.6
    seq = _traj(sim, [HOME, q], [0.0, 3.0])
    assert wait_for(
        lambda: any(
            s.command_seq == seq and s.state == "accepted" and s.command == "trajectory"
            for s in sim["status"].snapshot()
        ),
        10,
    )
    time.sleep(0.3)
    stop_seq = sim["stop"].put(RobotStop(_now(sim)))
    st = _states(sim, "trajectory", seq)
    assert st[-1].state == "aborted"
    assert _states(sim, "stop", stop_seq)[-1].state == "succeeded"
    q_stop = sim["js"].snapshot()[-1].position[:7]
    t_end = _now(sim) + 1.0
    assert wait_for(lambda: _now(sim) > t_end, 20)
    q_later = sim["js"].snapshot()[-1].position[:7]
    np.testing.assert_allclose(q_later, q_stop, atol=5e-3)  # it holds where it stopped
    assert 0.0 < q_stop[0] - HOME[0] < 0.6  # stopped part way
    _states(sim, "trajectory", _traj(sim, [q_later, HOME], [0.0, 2.0]))


def test_gripper_command_acknowledged_and_state_published(sim):
    st = _states(sim, "gripper", sim["grip"].put(GripperCommand(_now(sim), 0.02, 30.0)))
    assert [s.state for s in st] == ["accepted", "succeeded"]
    assert sim["gstate"].snapshot()[-1].width_m == pytest.approx(0.02, abs=0.003)
    bad = _states(sim, "gripper", sim["grip"].put(GripperCommand(_now(sim), 0.2, 30.0)))
    assert bad[-1].state == "rejected" and "width" in bad[-1].reason
    _states(sim, "gripper", sim["grip"].put(GripperCommand(_now(sim), 0.08, 30.0)))


def test_joint_states_at_100_hz_sim_time_and_truth_has_every_object(sim):
    js = sim["js"].snapshot()
    stamps = np.array([j.stamp_s for j in js[-200:]])
    span = stamps[-1] - stamps[0]
    assert span > 0 and (len(stamps) - 1) / span >= 99.0
    assert set(js[-1].names) >= set(PANDA_ARM_JOINTS)
    truth = sim["truth"].snapshot()[-1]
    assert truth.object_ids == tuple(o.name for o in ScenarioConfig().objects)
