"""ICP front-end node: depth frames of one camera in, PoseObservation messages out.

Thin: it pairs each depth frame with the camera info, the extrinsic and the joint
state nearest its stamp, calls :class:`estimator.frontend.core.FrontEnd`, and
publishes the observation or counts the rejection reason. Frames arrive faster than
they may be processed: only the newest waiting frame is kept (older ones are
counted as skipped).
"""

from __future__ import annotations

import bisect
import logging
import threading
from collections import Counter, deque

import numpy as np

from estimator.frontend.config import FrontendNodeConfig
from estimator.frontend.held import HeldObjects
from estimator.frontend.table_calibration import correct_extrinsic
from messages import keys
from messages.objects import load_object_model
from messages.robot import arm_and_gripper
from messages.se3 import make_T, rot_z
from messages.types import (
    CARRYING_STATES,
    AlternativePose,
    CameraExtrinsic,
    CameraInfo,
    DepthImage,
    ExecutorStatus,
    JointState,
    ObjectEstimate,
    PoseObservation,
    SceneObstacles,
    Symmetry,
)
from runtime.node import Node

__all__ = ["MOVING_STATES", "run"]

log = logging.getLogger(__name__)


#: executor states during which its object is carried: the back end's estimate of it is stale
#: from then until an estimate of a later epoch arrives (the front end then tracks from its own
#: latest observation, or registers globally)
MOVING_STATES = CARRYING_STATES
#: joint states kept for pairing with depth stamps (3 s at the driver's 100 Hz)
JOINT_STATE_HISTORY = 300


#: frames in a row without an observation of an object before the log says tracking is lost
LOST_AFTER_FRAMES = 3


class TrackingLog:
    """Says in the run log when an object stops being observed and why (which gates rejected the
    frames), and when it is observed again: one line each, not one per frame."""

    def __init__(self, after_frames: int) -> None:
        self.after = after_frames
        self._runs: dict[str, tuple[float, Counter, str]] = {}  # oid -> (since s, reasons, last)

    def miss(self, oid: str, stamp_s: float, code: str, reason: str) -> None:
        since, reasons, _ = self._runs.get(oid, (stamp_s, Counter(), ""))
        reasons[code] += 1
        self._runs[oid] = (since, reasons, reason)
        if sum(reasons.values()) == self.after:
            log.warning(
                "%s: no observation in the last %d frames (since %.2f s): %s; last: %s",
                oid,
                self.after,
                since,
                _histogram(reasons),
                reason,
            )

    def seen(self, oid: str, stamp_s: float) -> None:
        run = self._runs.pop(oid, None)
        if run is not None and sum(run[1].values()) >= self.after:
            log.info(
                "%s observed again at %.2f s after %d frames without (since %.2f s): %s",
                oid,
                stamp_s,
                sum(run[1].values()),
                run[0],
                _histogram(run[1]),
            )


def _histogram(reasons: Counter) -> str:
    return ", ".join(f"{k} x{n}" for k, n in reasons.most_common())


class _JointHistory:
    """Stamped arm joint positions + gripper width, nearest-stamp lookup."""

    def __init__(self, n: int):
        self._t: deque[float] = deque(maxlen=n)
        self._v: deque[tuple[np.ndarray, float]] = deque(maxlen=n)
        self._lock = threading.Lock()

    def add(self, js: JointState) -> None:
        q, w = arm_and_gripper(js)
        with self._lock:
            if self._t and js.stamp_s < self._t[-1]:
                self._t.clear()
                self._v.clear()
            self._t.append(js.stamp_s)
            self._v.append((q, w))

    def latest(self) -> tuple[np.ndarray, float] | None:
        with self._lock:
            return self._v[-1] if self._v else None

    def nearest(self, t: float, max_skew_s: float) -> tuple[np.ndarray, float] | None:
        with self._lock:
            ts = list(self._t)
            if not ts:
                return None
            i = bisect.bisect_left(ts, t)
            cands = [j for j in (i - 1, i) if 0 <= j < len(ts)]
            j = min(cands, key=lambda k: abs(ts[k] - t))
            if abs(ts[j] - t) > max_skew_s:
                return None
            return self._v[j]


class _Frontend:
    def __init__(self, cfg: FrontendNodeConfig, node: Node):
        from estimator.frontend.multi import MultiFrontEnd  # open3d, late

        self.cfg, self.node = cfg, node
        models = [load_object_model(i) for i in cfg.registered_ids]
        self.symmetry = {m.object_id: Symmetry.of_model(m) for m in models}
        self.core = MultiFrontEnd(cfg.advanced, models, cfg.hardware.hand)
        self.pub = node.publisher("estimator/observations", PoseObservation)
        self.pub_obstacles = node.publisher("estimator/obstacles", SceneObstacles)
        self._obstacles_at: float | None = None  # sim stamp of the last obstacle report
        self._n_obstacles = -1  # boxes in the last report (-1: none yet)
        self.info: CameraInfo | None = None
        self.extrinsics: deque[CameraExtrinsic] = deque(maxlen=50)
        self.joints = _JointHistory(JOINT_STATE_HISTORY)
        sf = cfg.advanced.self_filter
        self._plane_T_bc: np.ndarray | None = None  # the extrinsic of the last whole frame's plane
        self.held = HeldObjects(make_T(rot_z(sf.base_yaw_rad), sf.base_xyz_m))
        self.estimates: dict[str, ObjectEstimate] = {}
        self.last_T_bo: dict[str, np.ndarray] = {}
        self._min_epoch: dict[str, int] = {}  # estimates of older epochs are stale (object moved)
        self._moving: set[str] = set()
        self.focus: str | None = None  # the object the executor works on (its status says)
        self._frame: DepthImage | None = None
        self._cv = threading.Condition()
        self.n_ok = 0
        self.n_frames = 0
        self.stage_sum_s: dict[str, float] = {}
        self.lost = TrackingLog(LOST_AFTER_FRAMES)

    # ------------------------------------------------------------ callbacks
    def on_depth(self, d: DepthImage) -> None:
        with self._cv:
            if self._frame is not None:
                self.node.count("frames_skipped")
            self._frame = d
            self._cv.notify()

    def on_info(self, i: CameraInfo) -> None:
        self.info = i

    def on_extrinsic(self, e: CameraExtrinsic) -> None:
        self.extrinsics.append(e)

    def on_joint_state(self, js: JointState) -> None:
        self.joints.add(js)
        q, w = arm_and_gripper(js)
        self.held.update(q, w)

    def on_estimate(self, e: ObjectEstimate) -> None:
        oid = e.object_id
        if oid in self.symmetry and oid not in self._moving and e.epoch >= self._min_epoch.get(oid, 0):
            self.estimates[oid] = e

    def on_status(self, st: ExecutorStatus) -> None:
        """While the executor carries an object, forget the back end's estimate of it. The object
        it works on is processed in every frame (``MultiFrontEnd.process(focus=...)``)."""
        oid = st.object_id
        if oid not in self.symmetry:
            return
        self.focus = oid
        if st.state in MOVING_STATES and oid not in self._moving:
            self._moving.add(oid)
            e = self.estimates.pop(oid, None)
            self._min_epoch[oid] = max(self._min_epoch.get(oid, 0), (e.epoch + 1) if e else 0)
            # it moves with the hand until released: fixed in the hand where the fresh estimate
            # says (else where it was held before, else where it was last observed)
            still_held = oid in self.held and not self.held.released(oid)
            T_bo = e.T_bo if e is not None else (None if still_held else self.last_T_bo.get(oid))
            js = self.joints.latest()
            if T_bo is not None and js is not None:
                self.held.grasped(oid, T_bo, *js)
            log.info(
                "%s is being moved (executor %s): not tracking from the estimate%s",
                oid,
                st.state,
                ", predicted from the hand" if oid in self.held else "",
            )
        elif st.state not in MOVING_STATES and oid in self._moving:
            self._moving.discard(oid)

    # ------------------------------------------------------------ worker
    def _extrinsic_for(self, t: float) -> CameraExtrinsic | None:
        ex = list(self.extrinsics)
        if not ex:
            return None
        return min(ex, key=lambda e: abs(e.stamp_s - t))

    def next_frame(self) -> DepthImage | None:
        with self._cv:
            while self._frame is None and not self.node.stop.is_set():
                self._cv.wait(0.2)
            f, self._frame = self._frame, None
            return f

    def process(self, d: DepthImage) -> None:
        info, ext = self.info, self._extrinsic_for(d.stamp_s)
        if info is None or ext is None:
            self.node.count("frames_without_calibration")
            return
        if (info.height_px, info.width_px) != d.depth_m.shape:
            self.node.count("frames_size_mismatch")
            log.warning(
                "depth %s does not match camera_info %dx%d", d.depth_m.shape, info.width_px, info.height_px
            )
            return
        js = self.joints.nearest(d.stamp_s, self.cfg.advanced.joint_state_max_skew_s)
        if js is None:
            self.node.count("frames_without_joint_state")
        arm_q, width = (None, None) if js is None else js
        priors, covs = dict(self.last_T_bo), {}
        for oid in self.core.object_ids:  # a carried object: where the hand holds or released it
            T_pred = self.held.predicted(oid)
            if T_pred is not None:
                priors[oid] = T_pred
        for oid, e in self.estimates.items():
            priors[oid], covs[oid] = e.T_bo, e.cov_bo
        results = self.core.process(
            d.depth_m,
            info.K,
            ext.T_bc,
            arm_q=arm_q,
            gripper_width_m=width,
            priors=priors,
            prior_covs=covs,
            focus=self.focus,
        )
        self.n_frames += 1
        for oid, r in results.items():
            for k, v in r.timings_s.items():
                self.stage_sum_s[k] = self.stage_sum_s.get(k, 0.0) + v
            self._publish(d, ext, oid, r)
        self._report_obstacles(d, info, ext, arm_q, width, priors, results)

    def _report_obstacles(
        self, d: DepthImage, info: CameraInfo, ext: CameraExtrinsic, arm_q, width, priors, results
    ):
        """Every ``obstacles.every_s`` of sim time: the clusters no model explains, on
        ``estimator/obstacles`` (the objects where this frame observed them, else where the
        estimates, the hand or the last observation put them)."""
        oc = self.cfg.advanced.obstacles
        due = (
            self._obstacles_at is None
            or d.stamp_s - self._obstacles_at >= oc.every_s
            or d.stamp_s < self._obstacles_at
        )
        if not oc.enabled or not due:
            return
        known = dict(priors)
        for oid, r in results.items():
            if r.ok:
                known[oid] = r.observation.T_bo
        boxes, reason = self.core.obstacles(d.depth_m, info.K, ext.T_bc, known, arm_q, width)
        self._obstacles_at = d.stamp_s
        if reason:
            self.node.count("obstacle_reports_without_segmentation")
            return
        self.pub_obstacles.put(
            SceneObstacles(
                stamp_s=d.stamp_s,
                camera_id=self.cfg.camera_id,
                T_bx=tuple(b.T_bx for b in boxes),
                size_m=tuple(b.size_m for b in boxes),
                n_points=tuple(b.n_points for b in boxes),
            )
        )
        if len(boxes) != self._n_obstacles:
            log.info(
                "unknown obstacles at %.2f s: %d%s",
                d.stamp_s,
                len(boxes),
                "".join(
                    f"; [{b.T_bx[0, 3]:.3f}, {b.T_bx[1, 3]:.3f}] m, {1e3 * b.size_m[0]:.0f} x "
                    f"{1e3 * b.size_m[1]:.0f} x {1e3 * b.size_m[2]:.0f} mm, {b.n_points} pts"
                    for b in boxes[:5]
                ),
            )
            self._n_obstacles = len(boxes)

    def _calibrated(self, ext: CameraExtrinsic, r) -> tuple[np.ndarray, np.ndarray]:
        """The extrinsic corrected by the table plane (estimator.frontend.table_calibration): the
        frame's own plane, or for a camera that has not moved the last whole frame's."""
        tc = self.cfg.advanced.table_calibration
        if not r.used_roi and r.table_plane is not None:
            self._plane_T_bc = ext.T_bc
        plane_ok = self._plane_T_bc is not None and np.array_equal(self._plane_T_bc, ext.T_bc)
        if not tc.enabled or r.table_plane is None or not plane_ok:
            return ext.T_bc, ext.cov_bc
        try:
            c = correct_extrinsic(
                ext.T_bc,
                ext.cov_bc,
                r.table_plane,
                self.cfg.hardware.table.max_xyz_m[2],
                tc.tilt_sigma_rad,
                tc.offset_sigma_m,
                tc.gate_probability,
            )
        except (ValueError, np.linalg.LinAlgError) as e:
            self.node.count("table_calibration_failed")
            log.warning("table calibration failed: %s", e)
            return ext.T_bc, ext.cov_bc
        if not c.applied:
            n = self.node.count("table_calibration_refused")
            if n <= 3 or n % 50 == 0:
                log.warning(
                    "the table plane %s is implausible under the stated calibration (chi2 %.1f, 3 dof): "
                    "extrinsic not corrected (#%d)",
                    np.round(r.table_plane, 4).tolist(),
                    c.chi2,
                    n,
                )
        elif self.node.count("table_calibration_applied") == 1:
            log.info(
                "table plane corrects the extrinsic by roll %.2f mrad, pitch %.2f mrad, height %.2f mm (base "
                "frame; chi2 %.1f)",
                1e3 * c.delta[0],
                1e3 * c.delta[1],
                1e3 * c.delta[5],
                c.chi2,
            )
        return c.T_bc, c.cov_bc

    def _publish(self, d: DepthImage, ext: CameraExtrinsic, oid: str, r) -> None:
        if r.observation is None:
            n = self.node.count(f"frames_rejected/{r.reason_code}")
            if n <= 5 or n % 20 == 0:
                log.info("frame %.2f s, %s: no observation (#%d): %s", d.stamp_s, oid, n, r.reason)
            self.lost.miss(oid, d.stamp_s, r.reason_code, r.reason)
            return
        self.lost.seen(oid, d.stamp_s)
        o = r.observation
        T_bc, cov_bc = self._calibrated(ext, r)
        if oid not in self._moving and self.held.released(oid):
            self.held.forget(oid)  # set down and observed where it lies
        self.last_T_bo[oid] = o.T_bo
        self.pub.put(
            PoseObservation(
                stamp_s=d.stamp_s,
                object_id=oid,
                camera_id=self.cfg.camera_id,
                T_co=o.T_co,
                cov_co=o.cov_co,
                T_bc=T_bc,
                cov_bc=cov_bc + o.cov_systematic_c,
                fitness=o.fitness,
                inlier_rmse_m=o.inlier_rmse_m,
                correspondences=o.correspondences,
                points_used=o.points_used,
                symmetry=self.symmetry[oid],
                weak_directions=o.weak_directions,
                info_eig_ratio=o.info_eig_ratio,
                view_support=o.view_support,
                score=o.score,
                alternatives=tuple(AlternativePose(a.T_co, a.score) for a in o.alternatives),
            )
        )
        if o.close_alternatives:
            n = self.node.count(f"ambiguous_observations/{oid}")
            if n <= 3 or n % 50 == 0:
                log.info(
                    "%s at %.2f s: %d of %d near-symmetric alternatives score within the noise of the pose "
                    "(%s nats; #%d)",
                    oid,
                    d.stamp_s,
                    len(o.close_alternatives),
                    len(o.alternatives),
                    ", ".join(f"{a.score - o.score:+.1f}" for a in o.close_alternatives),
                    n,
                )
        self.n_ok += 1
        if self.n_ok <= 3 or self.n_ok % 25 == 0:
            t = r.timings_s
            log.info(
                "observation #%d of %s at %.2f s: fitness %.2f, rmse %.2f mm, %d pts, %d weak, "
                "t_bo = [%.3f, %.3f, %.3f] m, %.0f ms (%s)",
                self.n_ok,
                oid,
                d.stamp_s,
                o.fitness,
                1e3 * o.inlier_rmse_m,
                o.points_used,
                len(o.weak_directions),
                *o.T_bo[:3, 3],
                1e3 * sum(t.values()),
                ", ".join(f"{k} {1e3 * v:.0f}" for k, v in t.items()),
            )


def run(cfg: FrontendNodeConfig, node: Node) -> int:
    fe = _Frontend(cfg, node)
    cam = cfg.camera_id
    node.follow_clock()
    node.subscribe(keys.camera_topic("depth", cam)[0], DepthImage, fe.on_depth)
    node.subscribe(keys.camera_topic("camera_info", cam)[0], CameraInfo, fe.on_info)
    node.subscribe(keys.camera_topic("extrinsic", cam)[0], CameraExtrinsic, fe.on_extrinsic, camera_id=cam)
    node.subscribe("robot/joint_states", JointState, fe.on_joint_state)
    node.subscribe("estimator/estimates", ObjectEstimate, fe.on_estimate)
    node.subscribe("executor/status", ExecutorStatus, fe.on_status)
    while not node.stop.is_set():
        f = fe.next_frame()
        if f is None:
            continue
        try:
            fe.process(f)
        except ValueError as e:  # malformed inputs: counted, the node keeps running
            node.count("frames_failed")
            log.warning("frame %.2f s failed: %s", f.stamp_s, e)
    if fe.n_frames:
        means = {k: round(1e3 * v / fe.n_frames, 2) for k, v in fe.stage_sum_s.items()}
        log.info(
            "processed %d frames, %d observations; mean ms per frame by stage: %s (total %.1f)",
            fe.n_frames,
            fe.n_ok,
            means,
            sum(means.values()),
        )
    return 0
