"""The executor's planner (:class:`grasp_executor.ports.Planner`) over its own planning scene.

It holds the object model, the grasp database, the PyBullet planning scene (DIRECT mode, like
MoveIt's) and OMPL, and answers what the pick sequence asks: a grasp (selection by quality,
reachability, clearance and P(success) under the estimate's covariance), the closed-loop
approach controller, the straight lift, the place and the next wrist view. Frame b throughout.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np

from grasp_executor.config import ExecutorConfig
from grasp_executor.errors import ExecutionError
from grasp_executor.hypotheses import HypothesisGrasps
from grasp_executor.mesh_grasps import finger_blocked
from grasp_executor.ports import SceneView, ViewPath
from messages.objects import load_object_model
from messages.se3 import adjoint, inv, make_T
from messages.types import ObjectEstimate, PoseHypothesis
from messages.validate import check_spd

__all__ = ["NoFeasibleGrasp", "ScenePlanner", "failure_class_of", "format_best_rejections"]

log = logging.getLogger("grasp_executor.node")

TABLE_LIFT_CLEARANCE_M = 0.0005  # a raised grasp's open hand this far above the table's margin
TABLE_LIFT_MIN_M = 0.0001  # less is not raised (the clearance covers it)
BEST_REJECTED_PER_REASON = 3  # rejected candidates reported per reason when nothing is feasible
REPORT_MAX_CHARS = 2400  # of that report in the error message (an ExecutorStatus detail: <= 4096)


def failure_class_of(rejections: dict[str, int]) -> str:
    """Why no grasp was left: "no_plan" if some grasp failed only at the paths (they are checked
    after P(success): that grasp was certain and reachable enough, and more observations would
    not help it), else "too_uncertain" if some grasp was refused for its P(success), else
    "unreachable" (kinematics / collisions)."""
    if any(k.endswith("_path_infeasible") or k == "transit_no_plan" for k in rejections):
        return "no_plan"
    if rejections.get("estimate_too_uncertain"):
        return "too_uncertain"
    return "unreachable"


class NoFeasibleGrasp(ExecutionError):
    """No grasp passed selection. ``rejections``: every one; ``counts``: per reason; ``best``: the
    best-scored rejected candidates of each reason (``selection.best_rejections``); the counts
    and the best (grasp id, score, detail) are in the message."""

    def __init__(self, n_grasps: int, result, n_best: int = BEST_REJECTED_PER_REASON) -> None:
        from grasp_executor.selection import best_rejections

        self.counts: dict[str, int] = dict(result.counts)
        self.rejections = result.rejections
        self.best = best_rejections(result.rejections, n_best)
        self.ik_calls, self.stopped = result.ik_calls, result.stopped
        super().__init__(
            failure_class_of(self.counts),
            f"no feasible grasp of {n_grasps} ({self.ik_calls} IK solves, search {self.stopped}): "
            f"{self.counts}; best rejected: {format_best_rejections(self.best)}",
        )


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def format_best_rejections(best: dict, detail_chars: int = 70, max_chars: int = REPORT_MAX_CHARS) -> str:
    """``reason: id (score s): detail, ...; reason: ...``, each detail cut to ``detail_chars`` and
    the whole to ``max_chars`` (the executor status that carries it holds at most 4096)."""
    parts = []
    for k, v in best.items():
        parts.append(
            f"{k}: "
            + ", ".join(f"{r.grasp_id} (score {r.score:.3f}): {_cut(r.detail, detail_chars)}" for r in v)
        )
    return _cut("; ".join(parts), max_chars)


#: a grasp this close to one that failed when executed (its frame in o: translation, rotation)
#: is not chosen again while others are left: the estimate that chose it has not changed much
FAILED_NEIGHBOUR_M = 0.006
FAILED_NEIGHBOUR_RAD = math.radians(20.0)


class ScenePlanner:
    """Planning for one object ``cfg.object_id`` in the executor's planning scene.

    ``scene`` may be passed in (one PyBullet instance shared by several planners, e.g. in
    tests); otherwise one is created. The grasp database is loaded, or generated in memory
    when it is stale for this config (seconds).
    """

    def __init__(self, cfg: ExecutorConfig, scene=None) -> None:
        from grasp_executor.grasp_db import StaleDatabaseError, load_database

        self.cfg, self.object_id = cfg, cfg.object_id
        self.model = load_object_model(cfg.object_id)
        try:
            db = load_database(cfg.object_id, cfg)
        except StaleDatabaseError as e:  # e.g. another gripper config: generate it here (seconds)
            log.warning("%s; generating the grasp database in memory", e)
            db = load_database(cfg.object_id, cfg, on_stale="regenerate")
        self.db = db
        self.grasps = list(db.grasps)
        self.margins = {g.grasp_id: db.margins_of(i) for i, g in enumerate(self.grasps)}
        self._regions: dict = {}  # grasp id -> its tolerance region (depends on the grasp and cfg)
        self._adjoints: dict = {}  # grasp id -> Ad(T_og^-1) (6x6)
        self.last_search = None  # the SearchResult of the last select (diagnostics)
        self._failed: list[tuple[str, np.ndarray, str]] = []  # (grasp id, T_og, class) executed and failed
        self._hypotheses = HypothesisGrasps(self.model, cfg)
        self._blocked: dict[str, str] = {}  # grasp id -> finger_check's reason ("" clear)
        self._ik_budget_factor = 1  # doubled after a search that ran out of IK budget (a retry)
        self._scene_ids: list[str] = []  # the neighbours and boxes update_scene put in the scene
        self._models: dict = {cfg.object_id: self.model}  # object id -> model (None: not found)
        self._bounds: dict = {}  # object id -> collision-mesh bounds in o
        if scene is None:
            from grasp_executor.planning_scene import PlanningScene  # pybullet, late

            scene = PlanningScene(cfg)
        self.scene = scene

    # ------------------------------------------------------------ the rest of the table
    def update_scene(
        self, view: SceneView, T_bo_target: np.ndarray | None, q_rad: np.ndarray, width_m: float
    ) -> str:
        """Put the estimator's ``view`` of the other objects and unknown obstacles into the
        planning scene (:mod:`grasp_executor.scene_view`), replacing the previous one. Left out,
        and counted in the summary: a neighbour whose model is not on the search path; an
        obstacle box reaching into the target's model box at ``T_bo_target`` (the target's own
        points, seen off its estimate); a neighbour or box the robot at ``q_rad`` (fingers at
        ``width_m``, the held object included) already touches: what the arm is in contact with
        is the arm, what it holds, or a wrong estimate, and an obstacle inside the start
        of every path would refuse them all. Returns a one-line summary for the log."""
        from grasp_executor.scene_view import neighbour_margin_m
        from messages.boxes import boxes_overlap, model_box

        sc, scene = self.cfg.advanced.scene, self.scene
        self.clear_scene()
        skipped: dict[str, int] = {}
        target_box = None
        if T_bo_target is not None:
            target_box = model_box(T_bo_target, *self._bounds_o(self.model), sc.target_exclusion_m)

        def touching(oid: str) -> bool:
            return any(other == oid for _, other, _ in scene.collisions(q_rad, width_m))

        def add(oid: str, place, why_left_out: str) -> None:
            place()
            if touching(oid):
                scene.remove_object(oid)
                skipped[why_left_out] = skipped.get(why_left_out, 0) + 1
            else:
                self._scene_ids.append(oid)

        n_obj = n_box = 0
        for oid, e in view.neighbours.items() if sc.neighbours else ():
            if oid == self.object_id or oid in scene.attached:
                continue
            model = self._neighbour_model(oid)
            if model is None:
                skipped["unknown model"] = skipped.get("unknown model", 0) + 1
                continue
            margin = neighbour_margin_m(
                e.cov_bo, model.half_diagonal_m, sc.neighbour_sigma_factor, sc.neighbour_max_margin_m
            )
            add(
                oid,
                lambda m=model, e=e, mg=margin, o=oid: scene.set_object(o, m, e.T_bo, mg),
                "neighbour touching the robot",
            )
            n_obj += oid in self._scene_ids
        for rep in view.obstacles if sc.obstacles else ():
            for k, (T_bx, size) in enumerate(zip(rep.T_bx, rep.size_m, strict=True)):
                half = 0.5 * np.asarray(size, float) + sc.obstacle_padding_m
                if target_box is not None and boxes_overlap(T_bx, half, *target_box):
                    skipped["box on the target"] = skipped.get("box on the target", 0) + 1
                    continue
                bid = f"obstacle/{rep.camera_id}/{k}"
                ext = tuple(np.maximum(2.0 * half, 1e-3))
                add(bid, lambda b=bid, x=ext, T=T_bx: scene.set_box(b, x, T), "box touching the robot")
                n_box += bid in self._scene_ids
        left = ", ".join(f"{v} {k}" for k, v in sorted(skipped.items()))
        return f"{n_obj} neighbours, {n_box} obstacle boxes" + (f" (left out: {left})" if left else "")

    def clear_scene(self) -> None:
        """Remove the neighbours and boxes :meth:`update_scene` put into the scene."""
        for oid in self._scene_ids:
            if oid in self.scene.object_ids and oid not in self.scene.attached:
                self.scene.remove_object(oid)
        self._scene_ids = []

    def _neighbour_model(self, oid: str):
        """The model of neighbour ``oid`` (cached), None when it is not on the search path."""
        if oid not in self._models:
            try:
                self._models[oid] = load_object_model(oid)
            except (KeyError, ValueError, OSError) as e:
                log.warning("neighbour %s: no model (%s); not in the planning scene", oid, e)
                self._models[oid] = None
        return self._models[oid]

    def _bounds_o(self, model) -> tuple[np.ndarray, np.ndarray]:
        """The axis-aligned bounds (lo, hi) of ``model``'s collision mesh in o (cached)."""
        from messages.boxes import mesh_bounds

        b = self._bounds.get(model.object_id)
        if b is None:
            b = self._bounds[model.object_id] = mesh_bounds(model.collision_mesh()[0])
        return b

    # ------------------------------------------------------------ grasp
    def _region(self, grasp):
        """The grasp's tolerance region (:func:`grasp_executor.uncertainty.tolerance_region`), cached."""
        from grasp_executor.uncertainty import tolerance_region

        r = self._regions.get(grasp.grasp_id)
        if r is None:
            cfg = self.cfg
            r = tolerance_region(grasp, self.margins[grasp.grasp_id], cfg, cfg.advanced.uncertainty)
            self._regions[grasp.grasp_id] = r
        return r

    def _p_success_fns(self, cov_o: np.ndarray, ucfg=None):
        """(P(success) with the refusal reason, its cheap upper bound) under the estimate's
        covariance, with the settings and threshold ``ucfg`` (default ``advanced.uncertainty``):
        the bound is the smallest per-axis probability of the grasp-frame error (P of all axes
        inside <= P of each), from the diagonal of Ad(T_og^-1) cov_o Ad(T_og^-1)^T."""
        from grasp_executor.uncertainty import check_p_success, outer_box_bound

        ucfg = ucfg or self.cfg.advanced.uncertainty
        C = check_spd("cov_bo", cov_o, rel_tol=0.0)

        def p_success(grasp, T_bg):
            return check_p_success(grasp.T_og, cov_o, self._region(grasp), ucfg)

        def p_bound(grasp, T_bg):
            region = self._region(grasp)
            if region.empty:
                return 0.0
            A = self._adjoints.get(grasp.grasp_id)
            if A is None:
                A = self._adjoints[grasp.grasp_id] = adjoint(inv(grasp.T_og))
            sd = np.sqrt(np.maximum(np.sum((A @ C) * A, axis=1), 1e-300))
            return outer_box_bound(sd, region)

        return p_success, p_bound

    def select(self, est: ObjectEstimate, q_rad: np.ndarray, min_p_success: float | None = None):
        """The best grasp that passes every check (a Selection); :class:`NoFeasibleGrasp` (an
        ExecutionError with the class of :func:`failure_class_of`, the rejection counts and the best
        rejected candidates per reason) when none does. ``min_p_success``: refuse grasps below
        this P(success) instead of ``uncertainty.min_p_success`` (a last resort)."""
        from grasp_executor.selection import search_grasps

        cfg, oid = self.cfg, self.object_id
        self.scene.set_object(oid, self.model, est.T_bo)
        if self.model.symmetry == "continuous":  # the spin about the axis moves no grasp
            from grasp_executor.uncertainty import gauge_free_covariance

            est = dataclasses.replace(est, cov_bo=gauge_free_covariance(est.cov_bo, self.model.symmetry_axis))
        ucfg = cfg.advanced.uncertainty
        if min_p_success is not None:
            ucfg = dataclasses.replace(ucfg, min_p_success=min_p_success)
        p_success, p_bound = self._p_success_fns(est.cov_bo, ucfg)
        if est.hypotheses:  # near-symmetric: the grasp must work under every live hypothesis
            est = self.resting_hypotheses(est)
            p_success, p_bound = self._hypotheses.p_success_fns(est, p_success, p_bound, ucfg)
        clock = time.monotonic if cfg.advanced.selection.max_ik_wall_s > 0 else None
        grasps = self.table_lifted(self.grasps_for(est.T_bo), est.T_bo)
        sc = cfg.advanced.selection
        if self._ik_budget_factor > 1:  # a retry after a search that ran out of IK budget
            more = dataclasses.replace(sc, max_ik_calls=sc.max_ik_calls * self._ik_budget_factor)
            cfg = dataclasses.replace(cfg, advanced=dataclasses.replace(cfg.advanced, selection=more))
            log.info("selection: IK budget %d (x%d: the last search spent its budget)",
                     more.max_ik_calls, self._ik_budget_factor)  # fmt: skip
        res = search_grasps(
            grasps,
            est.T_bo,
            self.scene,
            q_rad,
            cfg,
            object_id=oid,
            p_success=p_success,
            p_bound=p_bound,
            clock=clock,
            grasp_check=self.finger_check,
        )
        log.info("selection: %d IK solves, search stopped: %s; %s", res.ik_calls, res.stopped, res.counts)
        self.last_search = res
        if res.selection is None and res.stopped == "calls":  # candidates left untried
            self._ik_budget_factor = min(2 * self._ik_budget_factor, sc.max_ik_budget_factor)
        elif res.selection is not None:
            self._ik_budget_factor = 1
        if res.selection is not None:
            return res.selection
        raise NoFeasibleGrasp(len(grasps), res)

    def table_lifted(self, grasps: list, T_bo: np.ndarray) -> list:
        """``grasps`` with each one whose open hand (the finger and palm boxes swept to the
        pre-grasp, :func:`grasp_executor.resting_grasps.table_pullback_m`) would come within
        ``collision.env_margin_m`` (+ 0.5 mm) of the table at ``T_bo`` raised along -z_g by
        what it lacks, when that is at most ``selection.max_table_lift_m``: a low object's grasps
        keep the fingertips 1 mm above the margin at the stored resting pose, so an estimate a mm
        low or tilted would otherwise refuse them all ("grasp_in_collision", the fingers in the
        table's margin: held-out rnd_625). The raised grasp is a new one (id ``<id>+<0.1 mm>``)
        whose tolerance region is the original's shifted by the lift (less depth on the pads)."""
        from grasp_executor.resting_grasps import lift_needed_m

        max_lift = self.cfg.advanced.selection.max_table_lift_m
        if max_lift <= 0.0 or not grasps:
            return grasps
        T_bg = np.einsum("ij,njk->nik", np.asarray(T_bo, float), np.array([g.T_og for g in grasps]))
        need = lift_needed_m(T_bg, self.cfg, self.cfg.pregrasp_offset_m, TABLE_LIFT_CLEARANCE_M)
        lift = (need >= TABLE_LIFT_MIN_M) & (need <= max_lift)  # less: the clearance covers it
        out = [self._lifted(g, float(d)) if up else g for g, d, up in zip(grasps, need, lift, strict=True)]
        if lift.any():
            log.info("%d grasps raised by up to %.1f mm: their hand in the table's margin at the estimate",
                     int(lift.sum()), 1e3 * float(need[lift].max()))  # fmt: skip
        return out

    def _lifted(self, grasp, d: float):
        """``grasp`` raised by ``d`` (m), rounded up to 0.1 mm (never less than it lacks) so that
        its id, pose and region agree."""
        from grasp_executor.grasps import Grasp

        steps = math.ceil(d * 1e4 - 1e-9)
        d = steps * 1e-4
        gid = f"{grasp.grasp_id}+{steps}"
        if gid not in self._regions:
            self._regions[gid] = self._region(grasp).shifted(np.array([0.0, 0.0, 0.0, 0.0, 0.0, -d]))
        T = np.asarray(grasp.T_og, float) @ make_T(t=(0.0, 0.0, -d))
        return Grasp(gid, T, grasp.width_m, grasp.quality, grasp.approach_axis_o, grasp.equivalence_class)

    def finger_check(self, grasp) -> str:
        """Why a finger of ``grasp`` would meet the object before its pad touches ("" when it
        would not), cached: the database's generator judged the pad window only. First the
        planning scene's own fingers (the simulator's shapes and margins) at the grasp's width
        plus ``selection.closure_clearance_m`` (:meth:`PlanningScene.finger_distance`: a part of
        the object beyond the fingertips or beside the pads that would stop the closing), then
        the inner faces above the pads on the mesh
        (:func:`grasp_executor.mesh_grasps.finger_blocked`).

        Measured (session 27, each usable grasp at its resting pose, PyBullet's finger hulls
        closed on the collision model): 254 of 774 grasps of held-out rnd_125 first touched at
        about 63 mm where 22 mm was expected, all passed by the mesh check (their fingertips on
        the object's body); the assets' duck and mug had 42 and 48 such grasps."""
        why = self._blocked.get(grasp.grasp_id)
        if why is None:
            why = self._closure_blocked(grasp) or finger_blocked(
                self._hypotheses.context(), grasp.T_og, grasp.width_m
            )
            self._blocked[grasp.grasp_id] = why
        return why

    def _closure_blocked(self, grasp) -> str:
        extra = self.cfg.advanced.selection.closure_clearance_m
        if extra <= 0.0:
            return ""
        w = grasp.width_m + extra
        if w > self.cfg.hardware.hand.max_width_m:  # not judged: the open hand is that wide
            return ""
        d = self.scene.finger_distance(self.object_id, grasp.T_og, w)
        if d > 0.0:
            return ""
        return (
            f"the fingers touch the object at {1e3 * w:.1f} mm ({1e3 * -d:.1f} mm deep), "
            f"{1e3 * extra:.0f} mm wider than the grasp's {1e3 * grasp.width_m:.1f} mm"
        )

    def resting_hypotheses(self, est: ObjectEstimate) -> ObjectEstimate:
        """``est`` without the hypotheses that lie on no stored resting pose, when ``est`` itself
        lies on one (``GraspDatabase.resting_pose_of``): an object left on the table rests on one
        of its stable poses, so a pose it cannot rest in has prior 0 (a mug on its side, its
        handle on the table, spun about its axis would hold the handle in the air or in the
        table). The dropped probability is spread over the others in proportion (Bayes), so the
        published total is kept."""
        db = self.db
        if not est.hypotheses or not db.resting or db.resting_pose_of(est.T_bo) is None:
            return est
        keep = tuple(h for h in est.hypotheses if db.resting_pose_of(h.T_bo) is not None)
        if len(keep) == len(est.hypotheses):
            return est
        total = est.probability + sum(h.probability for h in est.hypotheses)
        live = est.probability + sum(h.probability for h in keep)
        s = total / live if live > 0 else 1.0
        log.info(
            "%s: %d of %d near-symmetric hypotheses lie on no resting pose (prior 0): kept %d, "
            "estimate p %.2f -> %.2f",
            self.object_id, len(est.hypotheses) - len(keep), len(est.hypotheses), len(keep),
            est.probability, est.probability * s,
        )  # fmt: skip
        hyps = tuple(PoseHypothesis(h.T_bo, h.probability * s) for h in keep)
        return dataclasses.replace(est, probability=est.probability * s, hypotheses=hyps)

    def grasps_for(self, T_bo: np.ndarray) -> list:
        """The grasps worth IK at ``T_bo``: those the database labels usable from the resting
        pose the object lies on (``GraspDatabase.resting_pose_of``: the table rules, the open hand
        clear of the table), else (lying on nothing stored, or no grasp labelled usable) all;
        without the grasps that failed when executed, and those next to them (while any other
        is left)."""
        return self._without_failed(self._usable_at(T_bo))

    def _usable_at(self, T_bo: np.ndarray) -> list:
        k = None if self.db.usable is None else self.db.resting_pose_of(T_bo)
        if k is None:
            return self.grasps
        idx = self.db.usable_from(k)
        if len(idx) == 0:
            log.warning("%s: no grasp is labelled usable from resting pose %d; trying all", self.object_id, k)
            return self.grasps
        log.info(
            "%s lies on resting pose %d: %d of %d grasps usable",
            self.object_id,
            k,
            len(idx),
            len(self.grasps),
        )
        return [self.grasps[i] for i in idx]

    def grasp_failed(self, grasp, failure_class: str) -> None:
        self._failed.append((grasp.grasp_id, np.asarray(grasp.T_og, dtype=float), failure_class))
        log.info(
            "grasp %s failed (%s): it and the grasps next to it are not chosen again",
            grasp.grasp_id,
            failure_class,
        )

    def _without_failed(self, grasps: list) -> list:
        """``grasps`` less every one within FAILED_NEIGHBOUR_M and FAILED_NEIGHBOUR_RAD (grasp frame
        in o, the declared symmetries applied) of a failed grasp; all of them if none would be left."""
        if not self._failed:
            return grasps
        syms = [np.eye(4), *self.model.symmetries]
        failed = [S @ T for _, T, _ in self._failed for S in syms]
        kept = []
        for g in grasps:
            T = g.T_og
            near = False
            for F in failed:
                if np.linalg.norm(T[:3, 3] - F[:3, 3]) > FAILED_NEIGHBOUR_M:
                    continue
                c = 0.5 * (float(np.trace(F[:3, :3].T @ T[:3, :3])) - 1.0)
                if c >= math.cos(FAILED_NEIGHBOUR_RAD):
                    near = True
                    break
            if not near:
                kept.append(g)
        if not kept:
            log.warning("every grasp left is next to one that failed: trying them again")
            return grasps
        if len(kept) < len(grasps):
            log.info(
                "%d of %d grasps left out: next to a grasp that failed", len(grasps) - len(kept), len(grasps)
            )
        return kept

    def approach(self, grasp):
        """The closed-loop approach controller of ``grasp`` (the object's box follows each estimate)."""
        from grasp_executor.closed_loop import ApproachController

        return ApproachController(
            self.scene, self.cfg.advanced.approach, grasp.T_og, self.object_id, self.model
        )

    def onto_limits(self, q_rad: np.ndarray) -> np.ndarray:
        """:meth:`PlanningScene.onto_limits`."""
        return self.scene.onto_limits(q_rad)

    def lift_path(self, q_rad: np.ndarray, width_m: float) -> np.ndarray | None:
        """Straight up by ``lift_height_m`` from where the hand is at ``q_rad`` (the closed loop moved it)."""
        T_now = self.scene.fk(q_rad)
        return self._straight(q_rad, T_now, make_T(t=(0.0, 0.0, self.cfg.lift_height_m)) @ T_now, width_m)

    def retreat_path(self, q_rad: np.ndarray, width_m: float) -> np.ndarray | None:
        """Straight back along -z_g by ``pregrasp_offset_m`` from where the hand is at ``q_rad``:
        the line an approach came in on, reversed (out of a grasp that failed)."""
        T_now = self.scene.fk(q_rad)
        return self._straight(
            q_rad, T_now, T_now @ make_T(t=(0.0, 0.0, -self.cfg.pregrasp_offset_m)), width_m
        )

    def _straight(self, q_rad: np.ndarray, T_from: np.ndarray, T_to: np.ndarray, width_m: float):
        """The verified straight TCP path ``T_from`` -> ``T_to`` from ``q_rad`` (the object's own
        collision model ignored: the fingers are around it), or None."""
        from grasp_executor.motion import cartesian_path

        cfg, sc = self.cfg, self.cfg.advanced.selection
        return cartesian_path(
            self.scene,
            T_from,
            T_to,
            q_rad,
            sc.cartesian_step_m,
            max_joint_step_rad=sc.max_joint_step_rad,
            merge_tol_m=sc.cartesian_merge_tol_m,
            finger_width_m=min(width_m, cfg.gripper_open_width_m),
            ignore_object=self.object_id,
        )

    # ------------------------------------------------------------ place
    def hold(self, grasp, T_og: np.ndarray | None = None) -> None:
        """The object is in the hand, at ``inv(T_og)`` from the grasp frame (default the grasp's)."""
        self.scene.attach(self.object_id, self.model, inv(grasp.T_og if T_og is None else T_og))

    def in_hand_offset(self, grasp, q_rad: np.ndarray, seen: ObjectEstimate):
        """:func:`grasp_executor.in_hand.in_hand_offset` of the held object ``seen`` against
        ``grasp``, the hand at ``q_rad``, up to the model's symmetries."""
        from grasp_executor.in_hand import in_hand_offset

        m, cfg = self.model, self.cfg
        axis = None if m.symmetry != "continuous" or m.symmetry_axis is None else np.asarray(m.symmetry_axis)
        return in_hand_offset(
            grasp.T_og, self.scene.fk(q_rad), seen.T_bo, seen.cov_bo,
            cfg.max_in_hand_correction_m, cfg.max_in_hand_correction_rad, tuple(m.symmetries), axis,
        )  # fmt: skip

    def plan_place(self, T_og: np.ndarray, T_bo_before: np.ndarray, q_rad: np.ndarray, held_width_m: float):
        """:func:`grasp_executor.place.plan_place` in this scene, with the held object."""
        from grasp_executor.place import plan_place

        return plan_place(self.scene, self.cfg, T_og, T_bo_before, q_rad, held_width_m)

    def plan_descent_rest(self, plan, q_rad: np.ndarray, held_width_m: float):
        """:func:`grasp_executor.place.plan_descent_rest` in this scene, with the held object."""
        from grasp_executor.place import plan_descent_rest

        return plan_descent_rest(self.scene, self.cfg, plan, q_rad, held_width_m)

    def release(self, T_bo: np.ndarray) -> None:
        """Released where it was set down."""
        self.scene.detach(self.object_id, T_bo)

    def forget_held(self) -> None:
        """Failed while holding it: where it is is unknown."""
        if self.object_id in self.scene.attached:
            self.scene.remove_object(self.object_id)

    # ------------------------------------------------------------ new view
    def view_path(self, est: ObjectEstimate, grasp, q_rad: np.ndarray) -> ViewPath | None:
        """The best-ranked wrist view for ``grasp`` that OMPL finds a path to from ``q_rad``, or None."""
        from grasp_executor.ompl_planner import plan_joint_path
        from grasp_executor.view_planning import ViewPlanner

        cfg = self.cfg
        self.scene.set_object(self.object_id, self.model, est.T_bo)
        camera = cfg.scenario.camera(cfg.wrist_camera_id) if cfg.wrist_camera_id else None
        plan = ViewPlanner(self.scene, cfg.advanced.view, camera).plan(
            est.T_bo, est.cov_bo, self.model, grasp.T_og, q_rad, tuple(h.T_bo for h in est.hypotheses)
        )
        for view in plan.ranked:
            path = plan_joint_path(self.scene, q_rad, view.q, cfg.gripper_open_width_m, cfg.advanced.planner)
            if path.ok:
                return ViewPath(path.waypoints_q, np.asarray(view.std_post_g, dtype=float))
        log.info("no reachable wrist view with a plan (%d ranked)", len(plan.ranked))
        return None

    def best_by_quality(self):
        """The database's best grasp by quality (the view's target before any selection)."""
        return max(self.grasps, key=lambda g: g.quality)
