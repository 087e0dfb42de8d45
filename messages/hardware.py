"""The hardware every process reads: the arm, its hand and the table they work on.

Facts about the workcell, not tuning: one description shared by the simulator (what it builds
and how far its gripper opens), the front end's robot self filter (what it cuts out of a depth
image) and the executor (what it plans and grasps with). The defaults describe the Franka Emika
Panda with the Franka Hand as pybullet_data's ``franka_panda/panda.urdf`` models them, on a
1.4 m x 1.4 m table whose top is the plane z = 0 of the base frame b (the Panda base at the
origin). A deployment overrides them in the ``[hardware]`` table of its TOML; every node reads
the same table, so they cannot disagree.

Frames: b robot base (= world), ``link0..link7`` the arm's links, ``hand`` the Franka Hand
(``panda_hand``: the flange turned by -pi/4 about z), g the grasp/TCP frame (``panda_grasptarget``,
0.105 m along the hand's z; z_g the approach direction from the palm to the fingertips, y_g the
closing direction, origin midway between the finger pads). Units: m, rad, s, N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from messages.validate import require as _check

__all__ = [
    "ArmDescription",
    "HandDescription",
    "HardwareConfig",
    "PANDA_AMAX_RAD_S2",
    "PANDA_DH",
    "PANDA_FINGER_BOUNDS_M",
    "PANDA_FINGER_Z_M",
    "PANDA_FLANGE_D_M",
    "PANDA_HAND_BOUNDS_M",
    "PANDA_HAND_YAW_RAD",
    "PANDA_LINK_BOUNDS_M",
    "PANDA_READY_Q_RAD",
    "PANDA_TCP_Z_M",
    "PANDA_URDF",
    "PANDA_VMAX_RAD_S",
    "TableDescription",
]

#: the Panda's URDF in the pybullet_data package (the simulator and the planning scene load it)
PANDA_URDF = "franka_panda/panda.urdf"
#: the "ready" configuration (rad), joints 1..7
PANDA_READY_Q_RAD = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
#: Franka Emika Panda datasheet joint limits: velocity (rad/s) and acceleration (rad/s^2)
PANDA_VMAX_RAD_S = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
PANDA_AMAX_RAD_S2 = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)

# ---------------------------------------------------------------- kinematic model
#: Franka's published (Craig / modified) DH parameters (a_{i-1} m, d_i m, alpha_{i-1} rad) of
#: joints 1..7, ``T_{i-1,i} = RotX(alpha) TransX(a) RotZ(theta) TransZ(d)``: they reproduce the
#: link frames of PANDA_URDF (checked in tests/unit/test_self_filter.py)
PANDA_DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
PANDA_FLANGE_D_M = 0.107  # flange (link8) along link7's z
PANDA_HAND_YAW_RAD = -np.pi / 4  # the hand about the flange's z
PANDA_FINGER_Z_M = 0.0584  # finger joint origin in the hand frame
PANDA_TCP_Z_M = 0.105  # panda_grasptarget in the hand frame
#: collision-mesh bounds (min xyz, max xyz) in each link frame, m, rounded outwards to the
#: millimetre, from pybullet_data franka_panda/meshes/collision/*.obj
PANDA_LINK_BOUNDS_M = {
    "link0": ((-0.155, -0.095, -0.001), (0.072, 0.095, 0.141)),
    "link1": ((-0.055, -0.130, -0.193), (0.056, 0.056, 0.055)),
    "link2": ((-0.056, -0.195, -0.056), (0.055, 0.056, 0.130)),
    "link3": ((-0.055, -0.055, -0.122), (0.138, 0.112, 0.056)),
    "link4": ((-0.138, -0.056, -0.056), (0.056, 0.125, 0.112)),
    "link5": ((-0.056, -0.056, -0.265), (0.056, 0.130, 0.053)),
    "link6": ((-0.048, -0.052, -0.045), (0.133, 0.082, 0.057)),
    "link7": ((-0.045, -0.045, 0.051), (0.082, 0.082, 0.107)),
}
#: the hand in its frame; its z_max face (the palm between the fingers) looks into the gap
PANDA_HAND_BOUNDS_M = ((-0.032, -0.104, -0.026), (0.032, 0.101, 0.066))
#: the left finger in its link frame; the inner (gripping) face is y_min. The right finger is
#: the same mesh turned by pi about z (inner face y_max)
PANDA_FINGER_BOUNDS_M = ((-0.011, 0.0, 0.0), (0.011, 0.027, 0.054))


def _finite(v) -> bool:
    return bool(np.all(np.isfinite(np.asarray(v, dtype=float))))


@dataclass(frozen=True)
class ArmDescription:
    """The arm: its home configuration and the joint limits planning uses (rad, rad/s, rad/s^2).

    Position limits come from PANDA_URDF (the simulator checks every trajectory against them).
    """

    home_q_rad: tuple[float, ...] = PANDA_READY_Q_RAD
    joint_vmax_rad_s: tuple[float, ...] = PANDA_VMAX_RAD_S
    joint_amax_rad_s2: tuple[float, ...] = PANDA_AMAX_RAD_S2
    payload_kg: float = 3.0  # the Panda's rated payload (hand excluded)

    def __post_init__(self) -> None:
        for name in ("home_q_rad", "joint_vmax_rad_s", "joint_amax_rad_s2"):
            v = getattr(self, name)
            _check(len(v) == 7 and _finite(v), f"hardware.arm.{name} needs 7 finite values, got {v}")
        _check(min(self.joint_vmax_rad_s) > 0, "hardware.arm.joint_vmax_rad_s must be > 0")
        _check(min(self.joint_amax_rad_s2) > 0, "hardware.arm.joint_amax_rad_s2 must be > 0")
        _check(_finite([self.payload_kg]) and self.payload_kg > 0, "hardware.arm.payload_kg must be > 0")


@dataclass(frozen=True)
class HandDescription:
    """The parallel-jaw hand in the grasp frame g (m, N), measured on pybullet_data's
    ``franka_panda/meshes/collision/{hand,finger}.obj``.

    TCP: g is pybullet link ``tcp_link_index`` (11, ``panda_grasptarget``) times the transform
    (``tcp_offset_xyz_m``, ``tcp_rotvec_rad``), the identity for the Panda. Fingers: each pad's
    inner face lies on the finger-joint plane, so the opening width is the sum of the two finger
    joint positions (0 .. ``max_width_m``); a pad spans z_g in [pad_center_z -/+ pad_length/2]
    and x_g in [-/+ pad_width/2]; the fingertips end ``tcp_to_fingertip_m`` beyond the TCP and the
    hand's body starts ``tcp_to_palm_m`` behind it (along -z_g). The collision boxes of the
    fingers (``finger_*``) and the palm (``palm_*``; ``palm_depth_m`` behind the palm face) are
    what grasp generation and the P(success) model clear against.
    """

    max_width_m: float = 0.08
    max_force_n: float = 70.0
    tcp_link_index: int = 11  # panda_grasptarget
    tcp_offset_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tcp_rotvec_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pad_length_m: float = 0.020  # along z_g
    pad_width_m: float = 0.0175  # along x_g
    pad_center_z_m: float = -0.003  # pad centre on z_g relative to the TCP
    tcp_to_fingertip_m: float = 0.0072
    tcp_to_palm_m: float = 0.039
    finger_width_m: float = 0.021  # along x_g
    finger_thickness_m: float = 0.0264  # along y_g, outwards from the pad face
    finger_base_z_m: float = -0.0465  # a finger spans z_g in [finger_base_z, tcp_to_fingertip]
    palm_half_x_m: float = 0.0316
    palm_half_y_m: float = 0.104
    palm_depth_m: float = 0.092

    def __post_init__(self) -> None:
        for name in (
            "max_width_m",
            "max_force_n",
            "pad_length_m",
            "pad_width_m",
            "tcp_to_palm_m",
            "finger_width_m",
            "finger_thickness_m",
            "palm_half_x_m",
            "palm_half_y_m",
            "palm_depth_m",
        ):
            v = getattr(self, name)
            _check(math.isfinite(v) and v > 0.0, f"hardware.hand.{name} must be finite and > 0, got {v}")
        _check(self.finger_base_z_m < 0.0, "hardware.hand.finger_base_z_m must be < 0")
        _check(self.tcp_link_index >= 0, "hardware.hand.tcp_link_index must be >= 0")
        for name in ("tcp_offset_xyz_m", "tcp_rotvec_rad"):
            v = getattr(self, name)
            _check(len(v) == 3 and _finite(v), f"hardware.hand.{name} needs 3 finite values, got {v}")

    @property
    def finger_travel_m(self) -> float:
        """Travel of each finger (m): half the opening."""
        return 0.5 * self.max_width_m


@dataclass(frozen=True)
class TableDescription:
    """The table: a box whose top is the plane z = 0 of frame b (m)."""

    x_range_m: tuple[float, float] = (-0.4, 1.0)
    y_range_m: tuple[float, float] = (-0.7, 0.7)
    thickness_m: float = 0.05

    def __post_init__(self) -> None:
        _check(len(self.x_range_m) == 2 and self.x_range_m[0] < self.x_range_m[1], "empty table x_range_m")
        _check(len(self.y_range_m) == 2 and self.y_range_m[0] < self.y_range_m[1], "empty table y_range_m")
        _check(self.thickness_m > 0.0, "hardware.table.thickness_m must be > 0")

    @property
    def min_xyz_m(self) -> tuple[float, float, float]:
        return (self.x_range_m[0], self.y_range_m[0], -self.thickness_m)

    @property
    def max_xyz_m(self) -> tuple[float, float, float]:
        return (self.x_range_m[1], self.y_range_m[1], 0.0)


@dataclass(frozen=True)
class HardwareConfig:
    """``[hardware]``: the arm, the hand and the table (facts every node shares)."""

    arm: ArmDescription = field(default_factory=ArmDescription)
    hand: HandDescription = field(default_factory=HandDescription)
    table: TableDescription = field(default_factory=TableDescription)
