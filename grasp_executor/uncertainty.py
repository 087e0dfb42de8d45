"""Probability that a grasp succeeds under the object's pose uncertainty (numpy + scipy).

**Error model.** The back end reports ``T_bo = T_hat_bo @ Exp(xi)``, ``xi ~ N(0, Sigma_o)``
(GTSAM Pose3 tangent ``[rot, trans]``, right/body perturbation in o). The robot commands
``T_hat_bg = T_hat_bo @ T_og``, so relative to the *true* object the gripper sits at
``Exp(-xi) @ T_og`` instead of ``T_og``. Its error in the ideal grasp frame g is

    E = T_og^-1 @ Exp(-xi) @ T_og = Exp(-xi_g),   xi_g = Ad(T_og^-1) @ xi        (exact)

hence ``Sigma_g = Ad(T_og^-1) Sigma_o Ad(T_og^-1)^T`` (``messages.se3.adjoint`` is in the same
[rot, trans] order: ``T Exp(xi) T^-1 = Exp(Ad(T) xi)``). The physical error is
``e = [rotation vector of E (rad), TCP displacement E[:3, 3] (m)]``, equal to ``-xi_g`` to first
order; the closed form uses that linearisation, the Monte-Carlo estimate the exact ``E``.

**Tolerance region** (first order in ``e``: a gripper point p moves by ``t + omega x p``).
Axes of g: x along the pad width, y closing, z approach. ``W`` open width, ``w`` grasp width,
pads ``Wp`` (x) by ``L`` (z) centred at ``z = pc``. The geometry comes from
:class:`GraspMargins`, measured on the object mesh by mesh_grasps.py:

* y (finger clearance while the open fingers pass the object): ``|t_y + w_z x - w_x z| <= s``,
  ``s = (W - w)/2 - finger_clearance`` over the finger/object overlap (``|x| <= Wp/2``,
  ``|z| <= finger_lever``, the object's outermost layer along the fingers);
* x (pad support across the face): each pad keeps a fraction ``m`` of its width (or of its
  contact patch, if narrower) on the patch it touches, ``m = sqrt(min_contact_fraction)`` so
  the product over x and z keeps ``min_contact_fraction``; ``t_x in [x_shift_lo, x_shift_hi]``
  (levers: ``|pc| + L/2`` for w_y, ``w/2`` for w_z);
* z (depth): the same along the pad length, ``[z_shift_lo, z_shift_hi]``, and deeper at most
  ``deep_clearance`` (palm / fingertips reach the object; levers ``W/2`` for w_x,
  ``palm_half_x`` for w_y);
* friction: tilting the closing line by ``sqrt(w_x^2 + w_z^2)`` uses up the friction cone left
  by the grasp's own contact angle theta0: ``sqrt(w_x^2 + w_z^2) <= atan(mu) - theta0``, whose
  inscribed square gives ``|w_x|, |w_z| <= (atan(mu) - theta0) / sqrt(2)``; rotation about the
  closing axis y only moves the pads in the face plane (bounded by the x/z levers);
* every ``|w_j| <= max_rotation_rad`` (the first-order model's range).

The region is the **inscribed box** of that polytope: rotations may use ``rotation_share`` of
each translation constraint's room ``h_i`` (distance from 0 to its nearer bound), split
equally among the rotations with a lever on it; the translation bounds shrink by what the
rotation bounds can use (``sum_j lever_ij |w_j|max``). Inside the box every constraint holds to
first order, so its probability is a conservative estimate of the polytope's.

The box is conservative: it hands the rotations ``rotation_share`` of every translation's room
whatever the rotation error is, so at a few mrad of rotation error half of the room is lost. The
region therefore also keeps the polytope itself (:class:`Polytope`: the translation rows with
their levers, the friction disk ``hypot(w_x, w_z) <= atan(mu) - theta0``, the rotation range).

**Probability.** ``method = "polytope"`` (the default): the fraction of seeded samples of the
grasp-frame error ``e ~ N(0, Sigma_g)`` (the same standard normals for every grasp, so the
ranking does not jitter) that break no constraint of the polytope, at most the exact per-axis
probability of its outer box (an upper bound of P: the planner's cheap prior score uses it).
Closed form (``"closed_form"``): scipy's ``multivariate_normal.cdf`` of the correlated 6-D
Gaussian over the inscribed box (Genz integration, ~8 ms), skipped when the bounds from the
per-axis marginals (``1 - sum(1 - P_j) <= P <= min P_j``) already agree to 1e-6. Monte Carlo
(``"monte_carlo"``): seeded samples of ``xi``, exact ``E``, box membership. The box methods agree
for small covariances, the polytope's membership is the constraints written out (tested).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import multivariate_normal, norm

from grasp_executor.config import ExecutorConfig, UncertaintyConfig
from messages.se3 import adjoint, inv
from messages.validate import check_psd, check_spd, check_transform

__all__ = [
    "AXES",
    "GraspMargins",
    "POLYTOPE_CONSTRAINTS",
    "Polytope",
    "REFUSAL_REASON",
    "ToleranceRegion",
    "UncertaintyConfig",
    "axis_probabilities",
    "check_p_success",
    "exp_se3_batch",
    "gauge_free_covariance",
    "grasp_frame_covariance",
    "grasp_frame_errors",
    "outer_box_bound",
    "log_se3_batch",
    "p_success",
    "p_success_closed_form",
    "p_success_monte_carlo",
    "p_success_polytope",
    "polytope_violations",
    "tolerance_region",
]

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")  # error coordinates in g: [rotation rad, translation m]
REFUSAL_REASON = "estimate_too_uncertain"


@dataclass(frozen=True)
class GraspMargins:
    """Geometry of one grasp measured on the object mesh, in its grasp frame g (m, rad).

    ``x_shift_*`` / ``z_shift_*``: how far the gripper may shift along x_g / z_g while each pad
    keeps its share of the contact patch (module docstring); ``deep_clearance_m``: free travel
    along +z_g before the palm or a fingertip touches the object; ``finger_lever_m``: largest
    ``|z_g|`` of the object's outermost layer along the fingers; ``friction_angle_rad``:
    largest angle between the closing line and a contact's inward normal; ``mu`` friction.
    """

    x_shift_lo_m: float
    x_shift_hi_m: float
    z_shift_lo_m: float
    z_shift_hi_m: float
    deep_clearance_m: float
    finger_lever_m: float
    friction_angle_rad: float
    mu: float

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)], dtype=float)

    @classmethod
    def from_array(cls, a: np.ndarray) -> GraspMargins:
        return cls(*(float(v) for v in np.asarray(a, dtype=float).reshape(len(dataclasses.fields(cls)))))


@dataclass(frozen=True, eq=False)
class Polytope:
    """The first-order constraint set the inscribed box lies in (module docstring), on
    ``u = e + shift`` (order AXES; rad, m): for each translation row i (x, y, z of g)
    ``t_lo_i <= u_t,i - sum_j levers_ij |u_w,j|`` and ``u_t,i + sum_j levers_ij |u_w,j| <= t_hi_i``;
    ``hypot(u_wx, u_wz) <= friction_rad`` (the friction cone left by the contact angle); every
    ``|u_w,j| <= max_rotation_rad``. ``shift`` re-centres it (a grasp evaluated under another
    near-symmetric hypothesis)."""

    t_lo: np.ndarray  # (3,) m
    t_hi: np.ndarray  # (3,) m
    levers: np.ndarray  # (3, 3) m/rad: row = translation constraint, column = rotation axis
    friction_rad: float
    max_rotation_rad: float
    shift: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(6))

    def outer_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The smallest box on ``e`` around the polytope (each axis alone, the others at 0)."""
        r = min(self.friction_rad, self.max_rotation_rad)
        lo = np.concatenate([[-r, -self.max_rotation_rad, -r], self.t_lo]) - self.shift
        hi = np.concatenate([[r, self.max_rotation_rad, r], self.t_hi]) - self.shift
        return lo, hi

    def violations(self, e: np.ndarray) -> np.ndarray:
        """(N, 5) bool of errors ``e`` (N, 6): which constraint each breaks (columns: tx, ty, tz
        rows, friction, rotation range)."""
        u = np.asarray(e, dtype=float).reshape(-1, 6) + self.shift
        aw = np.abs(u[:, :3])
        used = aw @ self.levers.T  # (N, 3): what the rotations take of each translation's room
        t = u[:, 3:]
        rows = (t - used < self.t_lo) | (t + used > self.t_hi)
        fric = np.hypot(u[:, 0], u[:, 2]) > self.friction_rad
        rot = np.max(aw, axis=1) > self.max_rotation_rad
        return np.column_stack([rows, fric, rot])

    def shifted(self, d: np.ndarray) -> Polytope:
        return dataclasses.replace(self, shift=self.shift + np.asarray(d, dtype=float).reshape(6))


POLYTOPE_CONSTRAINTS = ("tx", "ty", "tz", "friction", "rotation")


@dataclass(frozen=True, eq=False)
class ToleranceRegion:
    """Box ``lower <= e <= upper`` on the grasp-frame error ``e`` (order AXES; rad, m), the
    inscribed box of ``polytope`` (the first-order constraints themselves, when known).

    ``reason`` is non-empty when the grasp has no tolerance at all (then P(success) = 0).
    """

    lower: np.ndarray
    upper: np.ndarray
    reason: str = ""
    polytope: Polytope | None = None

    @property
    def empty(self) -> bool:
        return bool(self.reason)

    def outer_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """A box that contains the region (the polytope's, else the box itself)."""
        if self.polytope is None:
            return self.lower, self.upper
        return self.polytope.outer_bounds()

    def shifted(self, d: np.ndarray) -> ToleranceRegion:
        """The region of ``e`` when ``e + d`` must lie in this one."""
        d = np.asarray(d, dtype=float).reshape(6)
        poly = None if self.polytope is None else self.polytope.shifted(d)
        return ToleranceRegion(self.lower - d, self.upper - d, self.reason, poly)


def gauge_free_covariance(cov_o: np.ndarray, axis_o: np.ndarray | None) -> np.ndarray:
    """``cov_o`` (6x6, [rot, trans], body frame of o) without its spin about a continuous
    symmetry axis ``axis_o`` (unit, through the origin of o; None: ``cov_o`` unchanged).

    A spin about that axis maps the object onto itself, so it moves no grasp relative to the
    surface; the back end's covariance along it is only what the front end stated (a gauge, often
    large: a cylinder's ICP cannot see it). Of each family of equivalent errors ``e + t n``
    (``n = [a, 0]`` the spin) the one without a spin component, ``e' = (I - n n^T) e``, stands for
    it: covariance ``P Sigma P`` with ``P = I - n n^T`` (the marginal of every other direction
    unchanged), plus ``1e-6`` of its largest variance along ``n`` to keep it positive definite
    (scipy's Gaussian CDF refuses a singular one)."""
    C = check_spd("cov_o", cov_o, rel_tol=0.0)
    if axis_o is None:
        return C
    n = np.zeros(6)
    n[:3] = np.asarray(axis_o, dtype=float) / np.linalg.norm(axis_o)
    P = np.eye(6) - np.outer(n, n)
    out = P @ C @ P
    out = 0.5 * (out + out.T)
    return out + 1e-6 * float(np.max(np.diag(out))) * np.outer(n, n)


def grasp_frame_covariance(T_og: np.ndarray, cov_o: np.ndarray, psd: bool = False) -> np.ndarray:
    """``Sigma_g = Ad(T_og^-1) Sigma_o Ad(T_og^-1)^T`` (6x6, [rot rad, trans m], frame g).

    ``cov_o`` must be positive definite, or with ``psd`` semi-definite (e.g. a calibration part)."""
    A = adjoint(inv(check_transform("T_og", T_og)))
    C = check_psd("cov_o", cov_o) if psd else check_spd("cov_o", cov_o, rel_tol=0.0)
    S = A @ C @ A.T
    return 0.5 * (S + S.T)


# --- batched SE(3) maps (same conventions as messages/se3.py, vectorised over N) -----------


def _hat_batch(w: np.ndarray) -> np.ndarray:
    W = np.zeros(w.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2], W[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    W[..., 1, 0], W[..., 2, 0], W[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return W


def _coeffs(th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sin(th)/th, (1 - cos th)/th^2, (th - sin th)/th^3 with series below 1e-4 rad."""
    small = th < 1e-4
    t = np.where(small, 1.0, th)
    t2 = th * th
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, 2.0 * np.sin(0.5 * t) ** 2 / t**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / t**3)
    return a, b, c


def exp_se3_batch(xi: np.ndarray) -> np.ndarray:
    """(N,4,4) ``Exp`` of (N,6) ``xi = [omega, v]`` (GTSAM order)."""
    xi = np.asarray(xi, dtype=float).reshape(-1, 6)
    w, v = xi[:, :3], xi[:, 3:]
    a, b, c = _coeffs(np.linalg.norm(w, axis=1))
    W = _hat_batch(w)
    W2 = W @ W
    eye = np.eye(3)
    T = np.tile(np.eye(4), (len(xi), 1, 1))
    T[:, :3, :3] = eye + a[:, None, None] * W + b[:, None, None] * W2
    J = eye + b[:, None, None] * W + c[:, None, None] * W2
    T[:, :3, 3] = np.einsum("nij,nj->ni", J, v)
    return T


def _log_so3_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (N,3,3) rotations (angles well below pi; near pi the axis degrades)."""
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    c = (np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0
    th = np.arctan2(0.5 * np.linalg.norm(v, axis=1), c)
    a, _, _ = _coeffs(th)
    return v / (2.0 * np.maximum(a, 1e-12))[:, None]


def log_se3_batch(T: np.ndarray) -> np.ndarray:
    """(N,6) ``[omega, v]`` logarithm of (N,4,4) transforms (inverse of :func:`exp_se3_batch`)."""
    T = np.asarray(T, dtype=float).reshape(-1, 4, 4)
    w = _log_so3_batch(T[:, :3, :3])
    _, b, c = _coeffs(np.linalg.norm(w, axis=1))
    W = _hat_batch(w)
    J = np.eye(3) + b[:, None, None] * W + c[:, None, None] * (W @ W)
    return np.concatenate([w, np.linalg.solve(J, T[:, :3, 3:4])[:, :, 0]], axis=1)


def grasp_frame_errors(T_og: np.ndarray, xi_o: np.ndarray) -> np.ndarray:
    """Physical gripper errors ``e`` (N,6; rotvec rad, TCP displacement m) in the ideal grasp
    frame, for true object poses ``T_hat @ Exp(xi_o)``: ``E = T_og^-1 Exp(-xi_o) T_og``."""
    T = check_transform("T_og", T_og)
    E = inv(T)[None] @ exp_se3_batch(-np.asarray(xi_o, dtype=float)) @ T[None]
    return np.concatenate([_log_so3_batch(E[:, :3, :3]), E[:, :3, 3]], axis=1)


# --- tolerance region ------------------------------------------------------------------------


def tolerance_region(
    grasp,
    margins: GraspMargins,
    cfg: ExecutorConfig | None = None,
    ucfg: UncertaintyConfig | None = None,
) -> ToleranceRegion:
    """The inscribed-box tolerance region of ``grasp`` (needs ``.width_m``; module docstring)."""
    cfg, ucfg = cfg or ExecutorConfig(), ucfg or UncertaintyConfig()
    gc, hand, mg = cfg.hardware.hand, cfg.hardware.hand, margins
    w, W = float(grasp.width_m), float(cfg.gripper_open_width_m)
    L, Wp, pc = gc.pad_length_m, gc.pad_width_m, gc.pad_center_z_m
    s = (W - w) / 2.0 - ucfg.finger_clearance_m
    pad_z = max(abs(pc - L / 2.0), abs(pc + L / 2.0))
    # translation constraints: [lo, hi] at zero rotation, levers of |w_x|, |w_y|, |w_z| (m/rad)
    rows = {
        "tx": (mg.x_shift_lo_m, mg.x_shift_hi_m, (0.0, pad_z, w / 2)),
        "ty": (-s, s, (mg.finger_lever_m, 0.0, Wp / 2)),
        "tz": (
            mg.z_shift_lo_m,
            min(mg.z_shift_hi_m, mg.deep_clearance_m),
            (W / 2, max(Wp / 2, hand.palm_half_x_m), 0.0),
        ),
    }
    nan6 = np.full(6, np.nan)
    fric = math.atan(mg.mu) - mg.friction_angle_rad
    if fric <= 0.0:
        return ToleranceRegion(nan6, nan6, f"no friction margin (theta0 {mg.friction_angle_rad:.3f} rad)")
    w_max = np.array([fric / math.sqrt(2.0), np.inf, fric / math.sqrt(2.0)])
    w_max = np.minimum(w_max, ucfg.max_rotation_rad)
    for name, (lo, hi, lev) in rows.items():
        room = float(np.min([-lo, hi]))  # NaN propagates
        if not room > 0.0:  # also NaN: no patch measured
            return ToleranceRegion(nan6, nan6, f"{name} has no room ([{lo * 1e3:.1f}, {hi * 1e3:.1f}] mm)")
        n_lev = sum(1 for x in lev if x > 0.0)
        for j, x in enumerate(lev):
            if x > 0.0:
                w_max[j] = min(w_max[j], ucfg.rotation_share * room / (n_lev * x))
    lower, upper = np.empty(6), np.empty(6)
    lower[:3], upper[:3] = -w_max, w_max
    for k, (lo, hi, lev) in enumerate(rows.values()):
        used = float(np.dot(lev, w_max))
        lower[3 + k], upper[3 + k] = lo + used, hi - used
    poly = Polytope(
        np.array([r[0] for r in rows.values()], dtype=float),
        np.array([r[1] for r in rows.values()], dtype=float),
        np.array([r[2] for r in rows.values()], dtype=float),
        float(fric),
        float(ucfg.max_rotation_rad),
    )
    return ToleranceRegion(lower, upper, polytope=poly)


# --- probabilities ---------------------------------------------------------------------------


def p_success_closed_form(cov_g: np.ndarray, region: ToleranceRegion, seed: int = 0) -> float:
    """P(lower <= e <= upper), e ~ N(0, cov_g): scipy's box CDF of the correlated Gaussian."""
    if region.empty:
        return 0.0
    c = check_spd("cov_g", cov_g, rel_tol=0.0)
    pa = axis_probabilities(c, region)
    hi, lo = float(np.min(pa)), float(1.0 - np.sum(1.0 - pa))  # Frechet / Bonferroni bounds
    if hi - lo <= 1e-6 or hi <= 1e-7:  # decided without the ~8 ms integration
        return float(np.clip(0.5 * (hi + max(lo, 0.0)), 0.0, 1.0))
    p = multivariate_normal.cdf(
        region.upper, mean=np.zeros(6), cov=c, lower_limit=region.lower, rng=np.random.default_rng(seed)
    )
    return float(np.clip(p, 0.0, 1.0))


def p_success_monte_carlo(
    T_og: np.ndarray, cov_o: np.ndarray, region: ToleranceRegion, n_samples: int = 20000, seed: int = 0
) -> float:
    """Fraction of ``xi ~ N(0, cov_o)`` whose exact grasp-frame error lies in the region."""
    if region.empty:
        return 0.0
    c = check_spd("cov_o", cov_o, rel_tol=0.0)
    xi = np.random.default_rng(seed).standard_normal((int(n_samples), 6)) @ np.linalg.cholesky(c).T
    e = grasp_frame_errors(T_og, xi)
    inside = np.all((e >= region.lower) & (e <= region.upper), axis=1)
    return float(np.mean(inside))


@functools.lru_cache(maxsize=4)
def _standard_normals(n: int, seed: int) -> np.ndarray:
    z = np.random.default_rng(seed).standard_normal((n, 6))
    z.flags.writeable = False
    return z


def polytope_violations(cov_g: np.ndarray, region: ToleranceRegion, n_samples: int = 20000, seed: int = 0):
    """(N, 5) bool: which first-order constraint (POLYTOPE_CONSTRAINTS) each of ``n_samples``
    seeded errors ``e ~ N(0, cov_g)`` breaks. The same standard normals serve every call."""
    c = check_spd("cov_g", cov_g, rel_tol=0.0)
    e = _standard_normals(int(n_samples), int(seed)) @ np.linalg.cholesky(c).T
    return region.polytope.violations(e)


def outer_box_bound(sd: np.ndarray, region: ToleranceRegion) -> float:
    """Upper bound of P(success) from the per-axis stds ``sd`` (6,) of the grasp-frame error: the
    smallest per-axis probability of the region's outer box (P of all inside <= P of each)."""
    lo, hi = region.outer_bounds()
    return float(np.min(norm.cdf(hi / sd) - norm.cdf(lo / sd)))


def p_success_polytope(
    cov_g: np.ndarray, region: ToleranceRegion, n_samples: int = 20000, seed: int = 0
) -> float:
    """P(e in the first-order polytope), e ~ N(0, cov_g) (frame g): the fraction of seeded
    samples that break no constraint (standard error <= 0.5 / sqrt(n_samples)), at most the
    exact per-axis probability of the polytope's outer box (so the sampling error never lifts it
    above that upper bound); the inscribed box's closed form when the region has no polytope."""
    if region.empty:
        return 0.0
    if region.polytope is None:
        return p_success_closed_form(cov_g, region, seed)
    bound = outer_box_bound(np.sqrt(np.diag(check_spd("cov_g", cov_g, rel_tol=0.0))), region)
    inside = 1.0 - np.mean(np.any(polytope_violations(cov_g, region, n_samples, seed), axis=1))
    return float(min(inside, bound))


def p_success(
    T_og: np.ndarray, cov_o: np.ndarray, region: ToleranceRegion, ucfg: UncertaintyConfig | None = None
) -> float:
    """P(success) of the grasp ``T_og`` for the object covariance ``cov_o`` (``ucfg.method``)."""
    ucfg = ucfg or UncertaintyConfig()
    if ucfg.method == "monte_carlo":
        return p_success_monte_carlo(T_og, cov_o, region, ucfg.mc_samples, ucfg.seed)
    if ucfg.method == "polytope":
        return p_success_polytope(grasp_frame_covariance(T_og, cov_o), region, ucfg.mc_samples, ucfg.seed)
    return p_success_closed_form(grasp_frame_covariance(T_og, cov_o), region, ucfg.seed)


def axis_probabilities(cov_g: np.ndarray, region: ToleranceRegion) -> np.ndarray:
    """Per-axis marginal P(lower_j <= e_j <= upper_j) (order AXES): which axes are critical."""
    if region.empty:
        return np.zeros(6)
    sd = np.sqrt(np.diag(check_spd("cov_g", cov_g, rel_tol=0.0)))
    return norm.cdf(region.upper / sd) - norm.cdf(region.lower / sd)


def check_p_success(
    T_og: np.ndarray, cov_o: np.ndarray, region: ToleranceRegion, ucfg: UncertaintyConfig | None = None
) -> tuple[float, str | None]:
    """``(p, None)`` if ``p >= ucfg.min_p_success``, else ``(p, reason)`` naming the weakest axis."""
    ucfg = ucfg or UncertaintyConfig()
    if region.empty:
        return 0.0, f"{REFUSAL_REASON}: grasp has no pose tolerance ({region.reason})"
    p = p_success(T_og, cov_o, region, ucfg)
    if p >= ucfg.min_p_success:
        return p, None
    cov_g = grasp_frame_covariance(T_og, cov_o)
    head = f"{REFUSAL_REASON}: p_success {p:.3f} < {ucfg.min_p_success:.3f}; "
    if ucfg.method == "polytope" and region.polytope is not None:
        broken = np.mean(polytope_violations(cov_g, region, ucfg.mc_samples, ucfg.seed), axis=0)
        c = int(np.argmax(broken))
        if c < 3:  # a translation row: its axis, std and room at zero rotation
            j, poly = 3 + c, region.polytope
            sd = 1e3 * math.sqrt(cov_g[j, j])
            lo, hi = 1e3 * (poly.t_lo[c] - poly.shift[j]), 1e3 * (poly.t_hi[c] - poly.shift[j])
            return p, head + (
                f"weakest axis {AXES[j]} (broken by {broken[c]:.3f}, std {sd:.2f} mm, "
                f"tolerance [{lo:.2f}, {hi:.2f}] mm)"
            )
        sd = math.degrees(math.sqrt(float(np.max(np.diag(cov_g)[:3]))))
        return (
            p,
            head
            + f"weakest: {POLYTOPE_CONSTRAINTS[c]} (broken by {broken[c]:.3f}, rotation std {sd:.2f} deg)",
        )
    pa = axis_probabilities(cov_g, region)
    j = int(np.argmin(pa))
    k, unit = (1e3, "mm") if j >= 3 else (180.0 / math.pi, "deg")
    sd = math.sqrt(cov_g[j, j]) * k
    return p, head + (
        f"weakest axis {AXES[j]} (P {pa[j]:.3f}, std {sd:.2f} {unit}, tolerance "
        f"[{region.lower[j] * k:.2f}, {region.upper[j] * k:.2f}] {unit})"
    )
