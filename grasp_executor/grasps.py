"""Antipodal parallel-jaw grasps generated from a box model (pure numpy).

A grasp is the pose ``T_og`` of the grasp frame g in the object frame o (z_g = approach,
y_g = closing direction, origin between the pads). For a box with half-extents h (object
origin = centre = centre of mass), for every closing axis c whose face separation fits the
gripper (``extent_c < max_width - width_margin``), every approach axis a != c and sign, both
closing signs, a few TCP depths d below the entry face and lateral offsets along the third
axis l, the TCP sits at ``-s_a (h_a - d) e_a + offset e_l``.

Quality in (0, 1] is the product of four physical factors (grasps scoring 0 are dropped):

* ``q_friction = 1 - theta / atan(mu)``: theta is the largest angle between the closing line
  and the inward normals of the two contacted faces (friction-cone antipodal margin; 0 for
  exactly opposite box faces, so 1 here, but computed from the contact geometry).
* ``q_torque = 1 - m g r / tau_max``: r is the distance from the centre of mass to the closing
  line, so ``m g r`` bounds the gravity torque about it in any orientation; ``tau_max =
  2 (2/3) mu F a`` is the torsional friction of two uniform-pressure soft pads of equivalent
  radius ``a = sqrt(pad area / pi)`` squeezed with ``F = grasp_force_n``. A load ``m g`` above
  the translational friction ``2 mu F`` makes every grasp infeasible.
* ``q_contact``: fraction of the pad area lying on the face (must be >= min_contact_fraction).
* ``q_slack = min(1, (w_open - width) / 2 / slack_ref_m)``: per-side opening slack, i.e.
  tolerance to a lateral pose error when closing.

Symmetries: the set is closed under ``model.symmetries`` (each ``S @ T_og`` is added if
missing), exact duplicates are removed, and grasps equal up to an object symmetry and/or the
gripper's own 180 deg flip about z_g share ``equivalence_class`` (same width and quality). They
stay distinct candidates, since each is a different robot pose for the same estimated object.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from grasp_executor.config import ExecutorConfig
from messages.objects import ObjectModel
from messages.se3 import make_T, rot_z

__all__ = ["Grasp", "box_grasps", "symmetry_group", "grasp_quality_factors"]

_AXES = "xyz"


@dataclass(frozen=True, eq=False)
class Grasp:
    """One grasp of an object: ``T_og`` (4x4, m), opening ``width_m`` of the contact faces."""

    grasp_id: str
    T_og: np.ndarray
    width_m: float
    quality: float  # in (0, 1], see module docstring
    approach_axis_o: np.ndarray  # unit z_g in frame o
    equivalence_class: int = 0  # equal up to object symmetry / gripper flip

    def __post_init__(self) -> None:
        T = np.array(self.T_og, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"grasp {self.grasp_id}: T_og must be a finite 4x4 array")
        if not 0.0 < self.quality <= 1.0:
            raise ValueError(f"grasp {self.grasp_id}: quality {self.quality} not in (0, 1]")
        if self.width_m <= 0.0:
            raise ValueError(f"grasp {self.grasp_id}: width_m must be > 0")
        a = np.array(self.approach_axis_o, dtype=float).reshape(3)
        T.flags.writeable = False
        a.flags.writeable = False
        object.__setattr__(self, "T_og", T)
        object.__setattr__(self, "approach_axis_o", a)


def symmetry_group(symmetries: tuple[np.ndarray, ...], max_size: int = 64) -> list[np.ndarray]:
    """Closure of ``{I} U symmetries`` under composition (rotations of frame o)."""
    group = [np.eye(4)]
    frontier = [np.asarray(S, dtype=float) for S in symmetries]
    while frontier:
        S = frontier.pop()
        if any(np.allclose(S, G, atol=1e-9) for G in group):
            continue
        group.append(S)
        if len(group) > max_size:
            raise ValueError(f"symmetries generate more than {max_size} elements")
        frontier.extend(S @ G for G in list(group))
    return group


def grasp_quality_factors(
    model: ObjectModel,
    cfg: ExecutorConfig,
    contacts_o: np.ndarray,
    normals_o: np.ndarray,
    closing_o: np.ndarray,
    contact_fraction: float,
    width_m: float,
) -> dict[str, float]:
    """The four quality factors (see module docstring) of a two-contact grasp.

    ``contacts_o`` (2,3) contact points (m, frame o) on the closing line, ``normals_o`` (2,3)
    outward face normals there, ``closing_o`` closing-line direction. Centre of mass = origin.
    """
    g, gc = cfg.advanced.grasp_gen, cfg.hardware.hand
    mu, F = float(model.friction), float(cfg.grasp_force_n)
    u = closing_o / np.linalg.norm(closing_o)
    # Friction cone: each contact pushes along +-u; the inward normal is -n.
    d = contacts_o[1] - contacts_o[0]
    u_line = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-12 else u
    th = max(
        math.acos(np.clip(float(-normals_o[0] @ u_line), -1.0, 1.0)),
        math.acos(np.clip(float(normals_o[1] @ u_line), -1.0, 1.0)),
    )
    q_fric = 1.0 - th / math.atan(mu)
    weight = model.mass_kg * g.gravity_m_s2
    a = math.sqrt(gc.pad_length_m * gc.pad_width_m / math.pi)
    tau_max = 2.0 * (2.0 / 3.0) * mu * F * a
    r = float(np.linalg.norm(np.cross(-contacts_o[0], u_line)))
    q_torque = 1.0 - weight * r / tau_max if weight < 2.0 * mu * F else 0.0
    slack = (cfg.gripper_open_width_m - width_m) / 2.0
    q_slack = min(1.0, slack / g.slack_ref_m)
    return {
        "friction": max(0.0, q_fric),
        "torque": max(0.0, q_torque),
        "contact": contact_fraction,
        "slack": max(0.0, q_slack),
    }


def _overlap(lo: float, hi: float, a: float, b: float) -> float:
    return max(0.0, min(hi, b) - max(lo, a))


def _base_grasps(model: ObjectModel, cfg: ExecutorConfig) -> list[Grasp]:
    g, gc = cfg.advanced.grasp_gen, cfg.hardware.hand
    h = np.asarray(model.extent_m, dtype=float) / 2.0
    E = np.eye(3)
    max_depth = gc.tcp_to_palm_m - g.palm_clearance_m
    out: list[Grasp] = []
    for c in range(3):
        width = 2.0 * h[c]
        if width >= gc.max_width_m - g.width_margin_m or width >= cfg.gripper_open_width_m:
            continue
        for a in (k for k in range(3) if k != c):
            lat = 3 - a - c
            for s_a in (1.0, -1.0):
                z = s_a * E[a]
                for s_c in (1.0, -1.0):
                    y = s_c * E[c]
                    x = np.cross(y, z)
                    R = np.column_stack([x, y, z])
                    for depth in g.depths_m:
                        if depth > max_depth:
                            continue
                        # pad spans depths pc +- L/2 below the entry face (centre pad_center_z_m along z_g)
                        pc = depth + gc.pad_center_z_m
                        f_len = _overlap(0.0, 2 * h[a], pc - gc.pad_length_m / 2, pc + gc.pad_length_m / 2)
                        for off in g.lateral_offsets_m:
                            f_wid = _overlap(
                                -h[lat], h[lat], off - gc.pad_width_m / 2, off + gc.pad_width_m / 2
                            )
                            frac = (f_len / gc.pad_length_m) * (f_wid / gc.pad_width_m)
                            if frac < g.min_contact_fraction:
                                continue
                            t = -s_a * (h[a] - depth) * E[a] + off * E[lat]
                            on_line = t - (t @ E[c]) * E[c]  # closing line meets the faces
                            contacts = np.array([on_line - h[c] * y, on_line + h[c] * y])
                            normals = np.array([-s_c * E[c], s_c * E[c]])
                            fac = grasp_quality_factors(model, cfg, contacts, normals, y, frac, width)
                            q = float(np.prod(list(fac.values())))
                            if q <= 0.0:
                                continue
                            gid = (
                                f"c{_AXES[c]}{'+' if s_c > 0 else '-'}"
                                f"_a{_AXES[a]}{'+' if s_a > 0 else '-'}"
                                f"_d{depth * 1e3:.0f}_o{off * 1e3:+.0f}"
                            )
                            out.append(Grasp(gid, make_T(R, t), width, min(q, 1.0), z.copy()))
    return out


def _key(T: np.ndarray) -> bytes:
    """Hashable pose key (rounded to 1e-7; -0.0 folded into 0.0)."""
    return (np.round(T[:3, :], 7) + 0.0).tobytes()


def box_grasps(model: ObjectModel, cfg: ExecutorConfig | None = None) -> list[Grasp]:
    """Antipodal grasps of the box ``model`` (see module docstring), best quality first.

    The result is closed under ``model.symmetries`` and free of duplicate poses; members of
    one ``equivalence_class`` are the same physical grasp on the (symmetric) object.
    """
    cfg = cfg or ExecutorConfig()
    base = _base_grasps(model, cfg)
    group = symmetry_group(tuple(model.symmetries)) if model.symmetry == "discrete" else [np.eye(4)]
    grasps: list[Grasp] = []
    index: dict[bytes, int] = {}

    def add(gr: Grasp) -> None:
        if _key(gr.T_og) not in index:
            index[_key(gr.T_og)] = len(grasps)
            grasps.append(gr)

    for gr in base:
        add(gr)
    for gr in base:  # close the set under the object's symmetries
        for k, S in enumerate(group[1:], start=1):
            T = S @ gr.T_og
            add(Grasp(f"{gr.grasp_id}@S{k}", T, gr.width_m, gr.quality, T[:3, 2].copy()))
    flip = make_T(rot_z(math.pi))
    cls = [-1] * len(grasps)
    n_cls = 0
    for i, gr in enumerate(grasps):
        if cls[i] >= 0:
            continue
        for S in group:
            for F in (np.eye(4), flip):
                j = index.get(_key(S @ gr.T_og @ F), -1)
                if j >= 0 and cls[j] < 0:
                    cls[j] = n_cls
        n_cls += 1
    out = [
        Grasp(gr.grasp_id, gr.T_og, gr.width_m, gr.quality, gr.approach_axis_o, cls[i])
        for i, gr in enumerate(grasps)
    ]
    out.sort(key=lambda gr: (-gr.quality, gr.grasp_id))
    return out
