"""Closed-loop approach: correct the commanded grasp pose at every new estimate (numpy + scipy).

**Error and correction law.** The commanded grasp pose ``V = T_bg_cmd`` (4x4, frame b) is where
the gripper would grasp if it went on along its approach axis z_g; the TCP is commanded at
``V @ Tz(-s)``, ``s`` (m) the approach distance still to go (pre-grasp offset down to 0). At
each new estimate ``T_bo_hat`` the target ``T_bg_target = T_bo_hat @ T_og`` is recomputed and

    e_k = log_se3(inv(V_k) @ T_bg_target,k)         (6-vector [rot rad, trans m], frame g of V_k)
    V_k+1 = V_k @ exp_se3(K @ e_k),   s_k+1 = max(0, s_k - step_m)

so a fixed target gives ``e_k+1 = log(exp(-K e_k) exp(e_k)) = (I - K) e_k`` (exact to first
order, and exact for a diagonal K acting on a pure rotation or a pure translation), and a
target that changes by ``w_k`` in its own grasp frame gives ``e_k+1 = (I - K) e_k + w_k``. The
error is measured at the *grasp* pose, not at the TCP's current point on the approach line:
advancing along the line then adds no lever-arm shear, and the approach line converges to the
current target's at the rate (I - K) (with K = I it *is* the current target's line).

**Stability.** ``rho(I - K) < 1`` is necessary and sufficient for the linear error recursion
to converge; :func:`check_gain` refuses any other gain.

**Prediction.** With white target increments of covariance Sigma_w (a random-walk target)
the stationary error covariance solves the discrete Lyapunov equation
``Sigma_e = (I-K) Sigma_e (I-K)^T + Sigma_w`` (:func:`stationary_error_covariance`). For a
*fixed* object the increments of the estimate are not white, so the controller propagates the
exact first-order covariance of the augmented state (true error eps_k = log(inv(V_k) T_bg_true),
estimate error m_k with ``T_bg_target = T_bg_true @ exp(m_k)``, ``e_k = eps_k + m_k``):

* ``estimate_model = "independent"``: the m_k are independent with covariance
  ``Sigma_g,k = Ad(T_og^-1) cov_o,k Ad(T_og^-1)^T`` (per-frame or short-window estimates). The
  stationary covariances are ``Sigma_eps = dlyap(I-K, K Sigma_g K^T)`` and
  ``Sigma_e = Sigma_eps + Sigma_g`` (:func:`independent_noise_covariances`); writing the same
  process as ``e_k+1 = (I-K) e_k + (m_k+1 - m_k)`` and feeding ``2 Sigma_g`` to the plain
  Lyapunov equation would over-predict Sigma_e by 1/k per axis (diagonal K = k I): the
  increments are correlated.
* ``estimate_model = "fused"``: the estimate is an efficient fusion of all observations so far
  (the back end's): ``m_k = F_k m_k-1 + nu_k`` with ``F_k = Sigma_g,k Sigma_g,k-1^-1`` (a
  static-state Kalman filter), so ``cov(m_j, m_k) = Sigma_g,max(j,k)``.

Both run the recursion (A = I - K, C_k = cov(eps_k, m_k)):
``cov(e_k) = P_k + Sigma_k + C_k + C_k^T``, ``P_k+1 = A P_k A^T + K Sigma_k K^T - A C_k K^T -
K C_k^T A^T``, ``cov(eps_k+1, m_k) = A C_k - K Sigma_k``, started from the planning estimate
(``eps_0 = -m_plan``).

*Calibration.* The back end states which part ``Sigma_b`` of the estimate's covariance comes from
the cameras' calibration (ObjectEstimate.cov_calib): an offset b that every estimate shares, so
``m_k = a_k + b`` and only a_k follows the model above (with ``Sigma_k - Sigma_b``). The
recursion then also carries ``D_k = cov(eps_k, b)`` (``D_0 = -Sigma_b``, ``D_k+1 = A D_k - K
Sigma_b``; C_k + D_k replaces C_k in P_k+1, and ``cov(e_k)`` adds ``Sigma_b + D_k + D_k^T``): the
measured error does not see b at all (it is in the command and in the target alike), the true
error converges to it. The per-axis ratio measured/predicted std of e over the steps after
``settle_steps`` is reported by :class:`ApproachStats`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from grasp_executor.config import ApproachConfig
from grasp_executor.gain import (
    ESTIMATE_MODELS,
    check_gain,
    gain_matrix,
    independent_noise_covariances,
    stationary_error_covariance,
)
from grasp_executor.uncertainty import grasp_frame_covariance
from messages.objects import ObjectModel
from messages.se3 import exp_se3, inv, log_se3, make_T
from messages.validate import check_psd, check_transform

if TYPE_CHECKING:  # PlanningScene imports pybullet: only the caller's instance is used
    from grasp_executor.planning_scene import PlanningScene

__all__ = [
    "AXES",
    "ESTIMATE_MODELS",
    "ApproachConfig",
    "ApproachController",
    "ApproachStats",
    "ErrorPredictor",
    "StepResult",
    "check_gain",
    "final_command",
    "gain_matrix",
    "grasp_frame_covariance",
    "independent_noise_covariances",
    "stationary_error_covariance",
]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # e in frame g: [rotation rad, translation m]
STATUSES = ("moving", "complete", "error_too_large", "unreachable", "collision", "joint_jump", "max_steps")


# --------------------------------------------------------------------------- gain and Lyapunov
class ErrorPredictor:
    """First-order covariance of the approach error under an estimate model (module docstring).

    ``Sigma_plan`` (6x6, frame g) is the covariance of the planning estimate the first command
    came from. Call :meth:`observe` with each new estimate's grasp-frame covariance (returns the
    predicted cov of the e_k about to be measured), then :meth:`advance` once the correction
    with gain ``K`` has been applied.
    """

    def __init__(
        self,
        K: np.ndarray,
        Sigma_plan: np.ndarray,
        model: str = "independent",
        Sigma_b: np.ndarray | None = None,
    ) -> None:
        if model not in ESTIMATE_MODELS:
            raise ValueError(f"estimate_model must be one of {ESTIMATE_MODELS}, got {model!r}")
        self.K = gain_matrix(K)
        self.model = model
        S = check_psd("Sigma_plan", Sigma_plan)
        Sb = np.zeros((6, 6)) if Sigma_b is None else check_psd("Sigma_b", Sigma_b)
        self.P = S.copy()  # cov(eps_k): the plan's error eps_0 = -m_plan = -(a_plan + b)
        self._C_prev = Sb - S  # cov(eps_k, a_k-1)
        self._S_prev = S - Sb
        self._C = np.zeros((6, 6))
        self._S = S - Sb
        self._Sb = Sb  # the calibration offset's covariance (one b for the whole approach)
        self._D = -Sb  # cov(eps_k, b)

    def observe(self, Sigma_k: np.ndarray, Sigma_b: np.ndarray | None = None) -> np.ndarray:
        """Predicted 6x6 covariance of the measured error e_k for an estimate of covariance
        Sigma_k, of which ``Sigma_b`` (default none) is the shared calibration offset's part."""
        Sb = self._Sb if Sigma_b is None else check_psd("Sigma_b", Sigma_b)
        S = check_psd("Sigma_k", Sigma_k) - Sb
        C = np.zeros((6, 6))
        if self.model == "fused":
            drop = self._S_prev - S  # an efficient fusion only shrinks its covariance
            scale = max(float(np.max(np.abs(self._S_prev))), 1e-300)
            if float(np.min(np.linalg.eigvalsh(0.5 * (drop + drop.T)))) >= -1e-6 * scale:
                F = np.linalg.solve(self._S_prev.T, S.T).T  # S @ inv(S_prev)
                C = self._C_prev @ F.T
            # else: the covariance grew (a new pose epoch): the estimate starts afresh
        self._C, self._S = C, S
        D = self._D
        cov = self.P + S + self._Sb + C + C.T + D + D.T
        return 0.5 * (cov + cov.T)

    def advance(self, corrected: bool = True) -> None:
        """Propagate through ``eps_k+1 = (I-K) eps_k - K m_k`` (after :meth:`observe`); a step
        whose correction was held back (``corrected`` False) has K = 0 and keeps eps."""
        K, C, S, D, Sb = self.K, self._C, self._S, self._D, self._Sb  # Sb: the plan's
        if not corrected:
            K = np.zeros((6, 6))
        A = np.eye(6) - K
        CD = C + D
        P = A @ self.P @ A.T + K @ (S + Sb) @ K.T - A @ CD @ K.T - K @ CD.T @ A.T
        self.P = 0.5 * (P + P.T)
        self._C_prev = A @ C - K @ S
        self._D = A @ D - K @ Sb
        self._S_prev = S

    def true_error_covariance(self) -> np.ndarray:
        """Predicted covariance of eps (command vs the true target) after the last advance."""
        return self.P.copy()


# ------------------------------------------------------------------------------ configuration
# ---------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class StepResult:
    """One update. ``q`` (7,) rad is the next configuration to command (None when refused);
    ``e`` the measured error (6,) before the correction; ``T_bg_cmd`` the commanded grasp
    pose and ``T_bg_tcp`` the TCP pose of ``q`` (4x4, frame b); ``remaining_m`` the approach
    distance left. ``status`` in STATUSES; ``ok`` False means the step was refused and the
    controller did not move (the node should hold and re-plan or abort with ``reason``); an ok step
    with a ``reason`` went on uncorrected: its correction was held back (it collided, was out of
    reach or a joint jump, the uncorrected advance was free)."""

    step: int
    status: str
    ok: bool
    complete: bool
    q: np.ndarray | None
    e: np.ndarray
    T_bg_cmd: np.ndarray
    T_bg_tcp: np.ndarray
    remaining_m: float
    predicted_cov_e: np.ndarray
    reason: str = ""


@dataclass
class ApproachStats:
    """Measured vs predicted error of the steps counted (after ``settle_steps``), per axis AXES."""

    n: int = 0
    sum_ee: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    sum_pred: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))

    def add(self, e: np.ndarray, cov_pred: np.ndarray) -> None:
        self.n += 1
        self.sum_ee += np.outer(e, e)
        self.sum_pred += cov_pred

    def merge(self, other: ApproachStats) -> ApproachStats:
        """Pool two sets of steps (e.g. several approaches)."""
        return ApproachStats(self.n + other.n, self.sum_ee + other.sum_ee, self.sum_pred + other.sum_pred)

    @property
    def measured_std(self) -> np.ndarray:
        """RMS of each error component (rad, m): the model's errors have zero mean."""
        return np.sqrt(np.diag(self.sum_ee) / max(self.n, 1))

    @property
    def predicted_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.sum_pred) / max(self.n, 1))

    @property
    def ratio(self) -> np.ndarray:
        """measured / predicted std per axis (NaN where nothing was predicted)."""
        pred = self.predicted_std
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(pred > 0, self.measured_std / pred, np.nan)

    def summary(self) -> dict:
        """JSON-ready per-axis figures (mrad for rotation, mm for translation)."""
        unit = np.r_[np.full(3, 1e3), np.full(3, 1e3)]
        return {
            "n": self.n,
            "axes": list(AXES),
            "measured_std_mrad_mm": np.round(unit * self.measured_std, 4).tolist(),
            "predicted_std_mrad_mm": np.round(unit * self.predicted_std, 4).tolist(),
            "ratio": np.round(self.ratio, 3).tolist(),
        }


def final_command(T_og: np.ndarray, T_bg_cmd: np.ndarray, cov_g: np.ndarray) -> dict:
    """JSON-ready final grasp command of an approach: the grasp, the commanded grasp pose (4x4,
    frame b, row-major) and the predicted covariance of its error against the real object
    (6x6, frame g), for a launcher or benchmark that can compare it with the world."""
    return {
        "T_og": np.round(T_og, 9).ravel().tolist(),
        "T_bg_cmd": np.round(T_bg_cmd, 9).ravel().tolist(),
        "predicted_true_cov_g": np.asarray(cov_g, dtype=float).ravel().tolist(),
    }


def _Tz(s: float) -> np.ndarray:
    return make_T(t=[0.0, 0.0, s])


# ------------------------------------------------------------------------------- controller
class ApproachController:
    """Closed-loop approach of one grasp ``T_og`` (4x4, frame o) through a :class:`PlanningScene`.

    ``start`` with the planning estimate and the pre-grasp configuration, then ``update`` at
    each new estimate: it returns the next configuration (IK seeded from ``q_current``,
    verified by FK, collision-free with the fingers open, finger contacts with ``object_id``
    allowed, joint jump <= ``max_joint_step_rad``). With ``model`` given the object's box in
    the scene is moved to every estimate. A gain with rho(I - K) >= 1 raises ValueError here.
    """

    def __init__(
        self,
        scene: PlanningScene,
        cfg: ApproachConfig,
        T_og: np.ndarray,
        object_id: str | None = None,
        model: ObjectModel | None = None,
        pregrasp_offset_m: float | None = None,
    ) -> None:
        self.scene, self.cfg = scene, cfg
        self.K = cfg.K()
        self.rho = check_gain(self.K) if cfg.closed_loop else 1.0
        self.T_og = check_transform("T_og", T_og)
        if model is not None and object_id is None:
            raise ValueError("ApproachController: model given without object_id")
        self.object_id, self.model = object_id, model
        off = scene.cfg.pregrasp_offset_m if pregrasp_offset_m is None else float(pregrasp_offset_m)
        if not (math.isfinite(off) and off >= 0):
            raise ValueError(f"pregrasp_offset_m must be >= 0, got {off}")
        self.pregrasp_offset_m = off
        self.stats = ApproachStats()
        self.history: list[StepResult] = []
        self.held_back = 0  # steps whose correction was held back (it collided or was unreachable)
        self._V: np.ndarray | None = None
        self._last_cov_o: np.ndarray | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    def start(
        self,
        T_bo_plan: np.ndarray,
        cov_o_plan: np.ndarray,
        q_start: np.ndarray,
        cov_calib_plan: np.ndarray | None = None,
    ) -> None:
        """Begin at the pre-grasp of the planning estimate; ``q_start`` must realise it
        (1 mm / 1 deg, else ValueError). ``cov_calib_plan``: the calibration part of
        ``cov_o_plan`` (frame o; ObjectEstimate.cov_calib), shared by every later estimate."""
        V = check_transform("T_bo_plan", T_bo_plan) @ self.T_og
        Sg = grasp_frame_covariance(self.T_og, cov_o_plan)
        Sb = None if cov_calib_plan is None else grasp_frame_covariance(self.T_og, cov_calib_plan, psd=True)
        T_tcp = V @ _Tz(-self.pregrasp_offset_m)
        e_t, e_r = self.scene.pose_error(T_tcp, np.asarray(q_start, float))
        if e_t > 1e-3 or e_r > math.radians(1.0):
            raise ValueError(f"q_start is {e_t * 1e3:.2f} mm / {math.degrees(e_r):.2f} deg off the pre-grasp")
        self._V, self._s = V, self.pregrasp_offset_m
        self._k, self._at_grasp, self._done = 0, 0, False
        self.predictor = ErrorPredictor(self.K, Sg, self.cfg.estimate_model, Sb)
        self.stats = ApproachStats()
        self.history = []
        self.held_back = 0

    @property
    def complete(self) -> bool:
        return bool(self._V is not None and self._done)

    @property
    def T_bg_cmd(self) -> np.ndarray:
        if self._V is None:
            raise ValueError("approach not started")
        return self._V.copy()

    def stationary_prediction(self, cov_o: np.ndarray) -> dict[str, np.ndarray]:
        """Stationary covariances (6x6, frame g) for estimates of covariance ``cov_o`` (frame o):
        ``measured`` (of e) and ``true`` (command vs the real object) under independent estimate errors;
        for the "fused" model the measured error decays to 0 and the true one to the estimate's."""
        Sg = grasp_frame_covariance(self.T_og, cov_o)
        if not self.cfg.closed_loop:
            return {"true": Sg, "measured": 2.0 * Sg}  # eps stays the plan's error
        if self.cfg.estimate_model == "fused":
            return {"true": Sg, "measured": np.zeros((6, 6))}
        true, meas = independent_noise_covariances(self.K, Sg)
        return {"true": true, "measured": meas}

    # -- one step ------------------------------------------------------------------------------
    def update(
        self,
        T_bo_hat: np.ndarray,
        cov_o: np.ndarray,
        q_current: np.ndarray,
        cov_calib: np.ndarray | None = None,
    ) -> StepResult:
        """Correct towards the new estimate and advance one step (see the class docstring);
        ``cov_calib`` the calibration part of ``cov_o`` (None: the plan's)."""
        if self._V is None:
            raise ValueError("approach not started: call start() first")
        if self._done:
            raise ValueError("approach already complete")
        T_bo_hat = check_transform("T_bo_hat", T_bo_hat)
        q_current = np.asarray(q_current, dtype=float).reshape(-1)
        if q_current.shape != (7,) or not np.all(np.isfinite(q_current)):
            raise ValueError(f"q_current must be 7 finite joint angles, got shape {q_current.shape}")
        Sg = grasp_frame_covariance(self.T_og, cov_o)
        e = log_se3(inv(self._V) @ T_bo_hat @ self.T_og)
        e_r, e_t = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        if e_t > self.cfg.max_error_translation_m or e_r > self.cfg.max_error_rotation_rad:
            return self._refuse(
                "error_too_large",
                e,
                f"estimate is {1e3 * e_t:.1f} mm / {math.degrees(e_r):.1f} deg from the command "
                f"(limits {1e3 * self.cfg.max_error_translation_m:.0f} mm / "
                f"{math.degrees(self.cfg.max_error_rotation_rad):.0f} deg): re-plan",
            )
        if self._k >= self.cfg.max_steps:
            return self._refuse("max_steps", e, f"no completion within {self.cfg.max_steps} steps")
        if self.model is not None:
            self.scene.set_object(self.object_id, self.model, T_bo_hat)
        V_new = self._V @ exp_se3(self.K @ e)
        s_new = self._s - self.cfg.step_m
        s_new = 0.0 if s_new < 1e-9 else s_new  # 0.1 - 10 x 0.01 is not exactly 0 in floats
        T_tcp = V_new @ _Tz(-s_new)
        q, status, reason = self._solve(T_tcp, q_current)
        held = ""
        if q is None and self.cfg.closed_loop and np.any(e):
            # The corrected pose collides (a finger near the table), is out of reach or a jump:
            # hold the correction back and advance along the current command, as the open loop
            # would, if that is free (checked against the newest estimate's object)
            q, st, why = self._solve(self._V @ _Tz(-s_new), q_current)
            if q is not None:
                V_new, held = self._V, f"{status}: {reason}"
                self.held_back += 1
            else:
                reason = f"{reason}; uncorrected: {st}: {why}"
        if q is None:
            return self._refuse(status, e, reason)
        Sb = None if cov_calib is None else grasp_frame_covariance(self.T_og, cov_calib, psd=True)
        cov_pred = self.predictor.observe(Sg, Sb)  # this step is accepted: the models advance
        self._last_cov_o = np.asarray(cov_o, dtype=float)
        self.predictor.advance(corrected=not held)
        if self._k >= self.cfg.settle_steps:
            self.stats.add(e, cov_pred)
        self._V, self._s, self._k = V_new, s_new, self._k + 1
        self._at_grasp += int(s_new == 0.0)
        self._done = self._at_grasp >= self.cfg.hold_steps
        status = "complete" if self._done else "moving"
        res = StepResult(
            self._k, status, True, self._done, q, e, V_new.copy(), self.scene.fk(q), s_new, cov_pred,
            f"correction held back ({held})" if held else "",
        )  # fmt: skip
        self.history.append(res)
        return res

    def _solve(self, T_tcp: np.ndarray, q_current: np.ndarray) -> tuple[np.ndarray | None, str, str]:
        sc, w, oid = self.scene, self.scene.cfg.gripper_open_width_m, self.object_id

        def free(q: np.ndarray) -> bool:
            return not sc.in_collision(q, w, oid)

        q = sc.ik(T_tcp, q_current, accept=free, max_seeds=self.cfg.ik_seeds)
        if q is None:
            q_any = sc.ik(T_tcp, q_current, max_seeds=self.cfg.ik_seeds)
            if q_any is None:
                return None, "unreachable", "no IK solution near the current configuration"
            hits = ", ".join(f"{a}-{b}" for a, b, _ in sc.collisions(q_any, w, oid)[:3])
            return None, "collision", f"the corrected pose collides: {hits}"
        jump = float(np.max(np.abs(q - q_current)))
        if jump > self.cfg.max_joint_step_rad:
            return None, "joint_jump", f"joint step {jump:.3f} rad > {self.cfg.max_joint_step_rad:.3f} rad"
        return q, "moving", ""

    def _refuse(self, status: str, e: np.ndarray, reason: str) -> StepResult:
        V, nan = self._V, np.full((6, 6), np.nan)
        res = StepResult(
            self._k, status, False, False, None, e, V.copy(), V @ _Tz(-self._s), self._s, nan, reason
        )
        self.history.append(res)
        return res

    def report(self) -> dict:
        """JSON-ready log of predicted vs measured (std per axis AXES, mrad / mm): the steps'
        statistics, the stationary prediction at the last estimate's covariance and the
        predicted std of the true error (command vs the real object) now."""
        out = {"rho": round(self.rho, 4), "steps": len(self.history), "stats": self.stats.summary()}
        out["held_back_steps"] = self.held_back
        if self._V is not None:
            out["final_command"] = final_command(self.T_og, self._V, self.predictor.true_error_covariance())
        if self._last_cov_o is not None:
            st = self.stationary_prediction(self._last_cov_o)
            for key in ("measured", "true"):
                out[f"stationary_{key}_std_mrad_mm"] = np.round(1e3 * np.sqrt(np.diag(st[key])), 4).tolist()
            sd = np.sqrt(np.diag(self.predictor.true_error_covariance()))
            out["predicted_true_std_mrad_mm"] = np.round(1e3 * sd, 4).tolist()
        return out
