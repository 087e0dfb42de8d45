"""Synthetic observation streams from a known pose, for checking the fusion (pure numpy, seeded).

Per stream a true T_bo (random yaw and position on the table) and observations from three
cameras (T_bc looking at the object, each with its extrinsic covariance cov_bc) made exactly
as the back end models them,

    T_co = inv(T_bc Exp(eta)) T_bo Exp(xi),   eta ~ N(0, cov_bc),  xi ~ N(0, cov_co),

with a fresh anisotropic cov_co per observation (per-axis sigma_t 1-2 mm, sigma_r 0.3-1 deg,
rotated at random). A fraction of the observations are gross outliers: T_co moved 2-10 cm and
turned 10-90 deg about random axes, reported with an ordinary covariance. ``posegrasp bench
backend`` and the back end's tests draw from here.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from estimator.backend.core import ObservationInput
from messages.se3 import adjoint, exp_se3, exp_so3, inv, look_at, make_T, rot_z

__all__ = ["Stream", "make_near_symmetric_stream", "make_stream"]


def _cameras(target) -> list[tuple[np.ndarray, np.ndarray]]:
    """(T_bc, cov_bc): two fixed cameras and a wrist camera (looser extrinsic: arm kinematics)."""
    out = []
    for eye, s_r, s_t in (
        ((1.05, 0.0, 0.55), 3e-4, 3e-4),
        ((0.5, 0.6, 0.5), 5e-4, 5e-4),
        ((0.55, 0.1, 0.45), 1e-3, 1e-3),
    ):
        out.append((look_at(eye, target), np.diag([s_r**2] * 3 + [s_t**2] * 3)))
    return out


def _random_rotation(rng) -> np.ndarray:
    q = rng.standard_normal(4)
    return exp_so3(2.0 * np.arccos(min(1.0, abs(q[3]) / np.linalg.norm(q))) * _unit(q[:3]))


def _unit(v) -> np.ndarray:
    return v / np.linalg.norm(v)


def _cov_co(rng) -> np.ndarray:
    R = _random_rotation(rng)
    B = np.zeros((6, 6))
    B[:3, :3] = B[3:, 3:] = R
    s = np.r_[np.radians(rng.uniform(0.3, 1.0, 3)), rng.uniform(1e-3, 2e-3, 3)]
    return B @ np.diag(s**2) @ B.T


@dataclasses.dataclass
class Stream:
    T_bo: np.ndarray  # the pose the stream was drawn from
    obs: list[ObservationInput]
    T_meas: list[np.ndarray]  # T_bc @ T_co
    cov_meas: list[np.ndarray]  # its covariance (GTSAM convention, body frame of o)
    inlier: np.ndarray  # bool per observation


def make_stream(
    rng: np.random.Generator, n: int, outlier_frac: float, shared_calibration: bool = False
) -> Stream:
    """``n`` observations of one static pose from the three cameras. Each camera's extrinsic
    error is drawn per observation, or with ``shared_calibration`` once per camera (a fixed
    calibration offset, as the simulator's) and the observations name their camera."""
    T_bo = make_T(rot_z(rng.uniform(-np.pi, np.pi)), (rng.uniform(0.4, 0.6), rng.uniform(-0.1, 0.1), 0.055))
    cams = _cameras(T_bo[:3, 3])
    offsets = (
        [np.linalg.cholesky(c) @ rng.standard_normal(6) for _, c in cams] if shared_calibration else None
    )
    obs, T_meas, cov_meas, inlier = [], [], [], np.ones(n, dtype=bool)
    for k in range(n):
        ci = int(rng.integers(len(cams)))
        T_bc, cov_bc = cams[ci]
        cov_co = _cov_co(rng)
        eta = np.linalg.cholesky(cov_bc) @ rng.standard_normal(6) if offsets is None else offsets[ci]
        xi = np.linalg.cholesky(cov_co) @ rng.standard_normal(6)
        T_co = inv(T_bc @ exp_se3(eta)) @ T_bo @ exp_se3(xi)
        if rng.random() < outlier_frac:
            inlier[k] = False
            w = _unit(rng.standard_normal(3)) * np.radians(rng.uniform(10.0, 90.0))
            T_co = T_co @ exp_se3(np.r_[w, _unit(rng.standard_normal(3)) * rng.uniform(0.02, 0.10)])
        A = adjoint(inv(T_co))
        cam = f"cam{ci}" if shared_calibration else ""
        obs.append(ObservationInput("obj", 0.1 * k, T_bc, cov_bc, T_co, cov_co, camera_id=cam))
        T_meas.append(T_bc @ T_co)
        cov_meas.append(cov_co + A @ cov_bc @ A.T)
    return Stream(T_bo, obs, T_meas, cov_meas, inlier)


def make_near_symmetric_stream(
    rng: np.random.Generator,
    n: int,
    N: np.ndarray,
    d_mean: float,
    d_std: float = 0.5,
    first_d: float | None = None,
    cameras: tuple[int, ...] = (0,),
) -> Stream:
    """``n`` observations of one static pose of a near-symmetric object whose alternative is
    ``T_bo @ N`` (N 4x4, frame o), as the front end reports them: both poses observed with noise
    (the same draw of the cameras' extrinsic error per observation), scored, the better-scoring one
    the primary and the other its alternative. ``d = score(T_bo @ N) - score(T_bo)`` is drawn per
    observation from N(``d_mean``, ``d_std``) (nats; negative: the true pose fits better), the first
    one ``first_d`` if given; the observations come from the given cameras (indices of
    :func:`_cameras`) in turn. ``inlier`` marks the observations whose primary is the true pose."""
    T_bo = make_T(rot_z(rng.uniform(-np.pi, np.pi)), (rng.uniform(0.4, 0.6), rng.uniform(-0.1, 0.1), 0.055))
    cams = _cameras(T_bo[:3, 3])
    obs, T_meas, cov_meas, true_first = [], [], [], np.ones(n, dtype=bool)
    for k in range(n):
        ci = cameras[k % len(cameras)]
        T_bc, cov_bc = cams[ci]
        cov_co = _cov_co(rng)
        eta = np.linalg.cholesky(cov_bc) @ rng.standard_normal(6)
        L = np.linalg.cholesky(cov_co)
        T_true = inv(T_bc @ exp_se3(eta)) @ T_bo @ exp_se3(L @ rng.standard_normal(6))
        T_alt = inv(T_bc @ exp_se3(eta)) @ T_bo @ N @ exp_se3(L @ rng.standard_normal(6))
        d = float(first_d) if (k == 0 and first_d is not None) else float(rng.normal(d_mean, d_std))
        s_true = float(rng.uniform(-50.0, -10.0))  # the frame's own level: only differences count
        (T_co, s), (T_other, s_other) = sorted(((T_true, s_true), (T_alt, s_true + d)), key=lambda x: -x[1])
        true_first[k] = T_co is T_true
        A = adjoint(inv(T_co))
        obs.append(
            ObservationInput(
                "obj",
                0.1 * k,
                T_bc,
                cov_bc,
                T_co,
                cov_co,
                camera_id=f"cam{ci}",
                score=s,
                alternatives=((T_other, s_other),),
            )
        )
        T_meas.append(T_bc @ T_co)
        cov_meas.append(cov_co + A @ cov_bc @ A.T)
    return Stream(T_bo, obs, T_meas, cov_meas, true_first)
