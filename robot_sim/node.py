"""Simulator node: steps the PyBullet world and publishes what a real Panda driver would.

Publishes clock, joint states, gripper state, depth + camera info + extrinsic per camera,
command statuses, and ground truth on ``sim/truth`` only. Commands (joint trajectories,
gripper commands, stops, and malformed ones) are decoded and handed to the driver's
command state machine (:mod:`robot_sim.driver`, which states the driver contract); the
statuses it emits are published on ``robot/command_status``. PyBullet is touched from the
stepping thread only: commands are queued by the driver and handled before each step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from messages import keys
from messages.attachment import Attachment
from messages.types import (
    CameraExtrinsic,
    CameraInfo,
    Clock,
    CommandStatus,
    DepthImage,
    GripperCommand,
    GripperState,
    JointState,
    JointTrajectory,
    ObjectPoses,
    RobotStop,
)
from robot_sim.config import SimConfig
from robot_sim.driver import Command, CommandDriver, DriverPolicy, InvalidCommand
from runtime.node import Node

__all__ = ["run"]

log = logging.getLogger(__name__)


class _Sim:
    def __init__(self, cfg: SimConfig, node: Node):
        from robot_sim.bullet_world import SimWorld  # heavy import, late

        self.cfg, self.node = cfg, node
        self.world = SimWorld(cfg)
        P = node.publisher
        self.pub_clock = P("clock", Clock)
        self.pub_js = P("robot/joint_states", JointState)
        self.pub_grip = P("robot/gripper/state", GripperState)
        self.pub_status = P("robot/command_status", CommandStatus)
        self.pub_truth = P("sim/truth", ObjectPoses)
        self.pub_cam = {}
        for cid in self.world.camera_ids:
            self.pub_cam[cid] = tuple(
                P(keys.camera_topic(kind, cid)[0], cls, drop_when_congested=(kind == "depth"))
                for kind, cls in (
                    ("depth", DepthImage),
                    ("camera_info", CameraInfo),
                    ("extrinsic", CameraExtrinsic),
                )
            )
        self.driver = CommandDriver(self.world, DriverPolicy.of(cfg), self.pub_status.put, node.count)

    # ------------------------------------------------------------ commands
    def submit(self, obj: Command, meta: Attachment) -> None:
        """Subscriber callback: queue a decoded command for the stepping thread."""
        self.driver.submit(obj, meta.seq)

    def invalid(self, kind: str) -> Callable[[str, Attachment | None], None]:
        """on_invalid hook: a malformed command is rejected on the status topic with its reason."""

        def _cb(reason: str, meta: Attachment | None) -> None:
            if meta is not None:  # without an attachment there is no sequence number to answer
                self.driver.submit(InvalidCommand(kind, reason), meta.seq)

        return _cb

    # ------------------------------------------------------------ publishing
    def publish_robot(self, t: float) -> None:
        js = self.world.joint_state()
        self.pub_js.put(JointState(t, js.names, js.positions, js.velocities, js.efforts))
        g = self.world.gripper_state()
        self.pub_grip.put(GripperState(t, g.width_m, g.force_n, g.contact, g.stalled, g.moving))

    def publish_camera(self, cid: str, snap) -> None:
        """Render ``cid`` at the physics snapshot ``snap``; the extrinsic is the one at that stamp."""
        f = self.world.render_depth(cid, snap)
        K, T_bc, cov = self.world.camera_calibration(cid, snap)
        dep, info, ext = self.pub_cam[cid]
        h, w = f.depth_m.shape
        dep.put(DepthImage(f.stamp_s, cid, f.depth_m))
        info.put(CameraInfo(f.stamp_s, cid, w, h, f.K))
        ext.put(CameraExtrinsic(f.stamp_s, cid, T_bc, cov))

    def publish_truth(self, t: float) -> None:
        poses = self.world.object_poses()
        self.pub_truth.put(ObjectPoses(t, tuple(poses), tuple(poses.values())))


def run(cfg: SimConfig, node: Node) -> int:
    sim = _Sim(cfg, node)
    for topic, cls, kind in (
        ("robot/joint_trajectory", JointTrajectory, "trajectory"),
        ("robot/gripper/command", GripperCommand, "gripper"),
        ("robot/stop", RobotStop, "stop"),
    ):
        node.subscribe(topic, cls, sim.submit, with_attachment=True, on_invalid=sim.invalid(kind))
    w = sim.world
    periods = {
        "clock": 1.0 / cfg.clock_rate_hz,
        "robot": 1.0 / cfg.joint_state_rate_hz,
        "truth": 1.0 / cfg.truth_rate_hz,
    }
    cams = {c.camera_id: 1.0 / c.rate_hz for c in cfg.scenario.cameras}
    next_t = {k: 0.0 for k in [*periods, *cams]}
    rtf = cfg.real_time_factor
    wall0, sim0 = time.monotonic(), w.time_s
    last_report = 0.0
    log.info(
        "simulating: physics %.0f Hz, real-time factor %s, cameras %s",
        cfg.advanced.physics_hz,
        rtf if rtf > 0 else "max",
        list(cams),
    )
    while not node.stop.is_set():
        sim.driver.before_step()
        w.step()
        t = w.time_s
        sim.driver.after_step()
        if t >= next_t["clock"]:
            sim.pub_clock.put(Clock(t))
            next_t["clock"] += periods["clock"]
        if t >= next_t["robot"]:
            sim.publish_robot(t)
            next_t["robot"] += periods["robot"]
        if t >= next_t["truth"]:
            sim.publish_truth(t)
            next_t["truth"] += periods["truth"]
        due = [cid for cid in cams if t >= next_t[cid]]
        if due:
            snap = w.snapshot()  # one physics state for every camera due at this step
            for cid in due:
                sim.publish_camera(cid, snap)
                next_t[cid] += cams[cid]
        if rtf > 0:
            ahead = (t - sim0) / rtf - (time.monotonic() - wall0)
            if ahead > 0.002:
                node.stop.wait(ahead)
        if t - last_report >= 10.0:
            last_report = t
            achieved = (t - sim0) / max(time.monotonic() - wall0, 1e-9)
            log.info("sim time %.1f s, real-time factor achieved %.2f", t, achieved)
    w.close()
    return 0
