"""Simulator node: steps the PyBullet world and publishes what a real Panda driver would.

Publishes clock, joint states, gripper state, depth + camera info + extrinsic per camera,
command acknowledgements, and ground truth on ``sim/truth`` only. Executes joint
trajectories, gripper commands and stop commands it receives; every command is
acknowledged (accepted / rejected with the reason) and then reported succeeded or
aborted. PyBullet is touched from the stepping thread only: commands are queued.
"""

from __future__ import annotations

import logging
import queue
import time

from messages import keys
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
from runtime.node import Node

__all__ = ["run"]

log = logging.getLogger(__name__)


class _Sim:
    def __init__(self, cfg: SimConfig, node: Node):
        from robot_sim.bullet_world import SimWorld  # heavy import, late

        self.cfg, self.node = cfg, node
        self.world = SimWorld(cfg)
        self.cmds: queue.Queue = queue.Queue(maxsize=256)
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
        self.traj_active: tuple[int, int] | None = None  # (command seq, world trajectory id)
        self.grip_active: tuple[int, float] | None = None  # (command seq, start sim time)
        self.scheduled: list[tuple[float, int, JointTrajectory]] = []  # (start stamp, seq, trajectory)

    # ------------------------------------------------------------ commands
    def enqueue(self, kind: str):
        def _cb(obj, meta) -> None:
            try:
                self.cmds.put_nowait((kind, obj, meta.seq))
            except queue.Full:
                self.node.count("commands_dropped")
                log.error("command queue full: %s %d dropped", kind, meta.seq)

        return _cb

    def invalid(self, kind: str):
        """on_invalid hook: a malformed command is rejected on the status topic with its reason."""

        def _cb(reason: str, meta) -> None:
            if meta is not None:  # without an attachment there is no sequence number to answer
                self.cmds.put_nowait(("invalid", (kind, reason), meta.seq))

        return _cb

    def _status(self, command: str, seq: int, state: str, reason: str = "") -> None:
        self.pub_status.put(CommandStatus(self.world.time_s, command, seq, state, reason))
        lvl = logging.WARNING if state in ("rejected", "aborted") else logging.INFO
        log.log(lvl, "%s #%d %s%s", command, seq, state, f": {reason}" if reason else "")

    def handle_commands(self) -> None:
        while True:
            try:
                kind, obj, seq = self.cmds.get_nowait()
            except queue.Empty:
                return
            if kind == "invalid":
                command, reason = obj
                self._status(command, seq, "rejected", f"malformed message: {reason}")
            elif kind == "trajectory":
                self._on_trajectory(obj, seq)
            elif kind == "gripper":
                self._on_gripper(obj, seq)
            elif kind == "stop":
                self.world.stop()
                for _, s_seq, _tr in self.scheduled:
                    self._status("trajectory", s_seq, "aborted", "canceled by a stop command")
                self.scheduled.clear()
                if self.traj_active:
                    self._status("trajectory", self.traj_active[0], "aborted", "stopped by a stop command")
                    self.traj_active = None
                self._status("stop", seq, "succeeded", "holding position")

    def _stale(self, stamp_s: float) -> str:
        """Reason a command stamped ``stamp_s`` is too old to execute ("" if it is not)."""
        age = self.world.time_s - stamp_s
        if stamp_s > 0.0 and age > self.cfg.max_command_age_s:
            return f"stale: stamped {age:.3f} s ago (max_command_age_s {self.cfg.max_command_age_s})"
        return ""

    def _on_trajectory(self, tr: JointTrajectory, seq: int) -> None:
        w = self.world
        why = self._stale(tr.stamp_s)
        if not why and tr.stamp_s > w.time_s + 0.5 / w.cfg.advanced.physics_hz:
            # scheduled: checked now against the current state, and again when it starts
            try:
                w.check_trajectory(tr.joint_names, tr.positions, tr.times_from_start_s)
            except ValueError as e:
                why = str(e)
            else:
                self.scheduled.append((tr.stamp_s, seq, tr))
                self.scheduled.sort(key=lambda x: x[0])
                self._status("trajectory", seq, "accepted", f"scheduled to start at {tr.stamp_s:.3f} s")
                return
        if why:
            self.node.count("trajectories_rejected")
            self._status("trajectory", seq, "rejected", why)
            return
        self._start_trajectory(tr, seq, scheduled=False)

    def _start_trajectory(self, tr: JointTrajectory, seq: int, scheduled: bool) -> None:
        """Start ``tr`` now. A fresh command that fails is rejected; a scheduled one (already
        accepted) that cannot start at its stamp is aborted."""
        try:
            tid = self.world.start_trajectory(tr.joint_names, tr.positions, tr.times_from_start_s)
        except ValueError as e:
            if scheduled:
                self._status("trajectory", seq, "aborted", f"could not start at its stamp: {e}")
            else:
                self.node.count("trajectories_rejected")
                self._status("trajectory", seq, "rejected", str(e))
            return
        if self.traj_active:
            self._status("trajectory", self.traj_active[0], "aborted", f"replaced by #{seq}")
        self.traj_active = (seq, tid)
        if not scheduled:
            dur = float(tr.times_from_start_s[-1])
            self._status("trajectory", seq, "accepted", f"{len(tr.positions)} points, {dur:.2f} s")

    def start_scheduled(self) -> None:
        while self.scheduled and self.scheduled[0][0] <= self.world.time_s:
            _, seq, tr = self.scheduled.pop(0)
            self._start_trajectory(tr, seq, scheduled=True)

    def _on_gripper(self, g: GripperCommand, seq: int) -> None:
        why = self._stale(g.stamp_s)
        if why:
            self._status("gripper", seq, "rejected", why)
            return
        try:
            self.world.gripper_command(g.width_m, g.max_force_n)
        except ValueError as e:
            self._status("gripper", seq, "rejected", str(e))
            return
        if self.grip_active:
            self._status("gripper", self.grip_active[0], "aborted", f"replaced by #{seq}")
        self.grip_active = (seq, self.world.time_s)
        self._status("gripper", seq, "accepted", f"width {g.width_m:.3f} m, force {g.max_force_n:.0f} N")

    def check_progress(self) -> None:
        w = self.world
        if self.traj_active:
            st = w.trajectory_state()
            seq, tid = self.traj_active
            if st.trajectory_id == tid and st.state in ("succeeded", "aborted", "canceled"):
                state = "succeeded" if st.state == "succeeded" else "aborted"
                self._status("trajectory", seq, state, f"{st.state}, final error {st.error_rad:.4f} rad")
                self.traj_active = None
        if self.grip_active:
            seq, t0 = self.grip_active
            gs = w.gripper_state()
            if w.time_s - t0 > 0.05 and not gs.moving:
                reached = abs(gs.width_m - gs.target_width_m) <= w.cfg.advanced.gripper_width_tolerance_m
                if reached or gs.stalled:
                    why = "reached" if reached else "stalled (blocked)"
                    self._status(
                        "gripper",
                        seq,
                        "succeeded",
                        f"{why} at width {gs.width_m:.4f} m, force {gs.force_n:.1f} N",
                    )
                    self.grip_active = None
            if self.grip_active and w.time_s - t0 > w.cfg.advanced.gripper_timeout_s:
                self._status(
                    "gripper", seq, "aborted", f"did not settle in {w.cfg.advanced.gripper_timeout_s} s"
                )
                self.grip_active = None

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
    node.subscribe(
        "robot/joint_trajectory",
        JointTrajectory,
        sim.enqueue("trajectory"),
        with_attachment=True,
        on_invalid=sim.invalid("trajectory"),
    )
    node.subscribe(
        "robot/gripper/command",
        GripperCommand,
        sim.enqueue("gripper"),
        with_attachment=True,
        on_invalid=sim.invalid("gripper"),
    )
    node.subscribe(
        "robot/stop", RobotStop, sim.enqueue("stop"), with_attachment=True, on_invalid=sim.invalid("stop")
    )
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
        sim.handle_commands()
        sim.start_scheduled()
        w.step()
        t = w.time_s
        sim.check_progress()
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
