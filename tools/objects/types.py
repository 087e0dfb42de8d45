"""The options, intermediate result and outcome of ``objects add`` (see :mod:`tools.objects.pipeline`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grasp_executor.config import ExecutorConfig
from tools.objects.decompose import DecompositionConfig
from tools.objects.mesh_repair import MassProperties, RepairReport
from tools.objects.stability import RestingPose, UsableCount
from tools.objects.symmetry import SymmetryConfig, SymmetryResult

__all__ = ["AddOptions", "AddResult", "PreparedObject"]


@dataclass(frozen=True)
class AddOptions:
    """Settings of ``objects add``; units m, kg, kg/m^3."""

    scale: float = 1.0  # file units -> m
    mass_kg: float | None = None  # None: density x volume
    density_kg_m3: float = 600.0  # hard wood / dense plastic foam, as assets/objects/generate.py
    friction: float = 0.8  # Coulomb coefficient (the model loader's default)
    min_extent_m: float = 0.005  # largest extent below this: unknown units
    max_extent_m: float = 2.0  # largest extent above this: unknown units
    min_volume_m3: float = 1e-9  # 1 mm^3
    max_hole_area_frac: float = 0.02
    min_usable_grasps: int = 10
    symmetry: SymmetryConfig = field(default_factory=SymmetryConfig)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)  # hand and grasp-database settings

    @property
    def max_width_m(self) -> float:
        """The widest object the open hand takes with its margin (as the grasp generator)."""
        e = self.executor
        return min(e.hardware.hand.max_width_m - e.advanced.grasp_gen.width_margin_m, e.gripper_open_width_m)


@dataclass(frozen=True, eq=False)
class PreparedObject:
    """Everything :func:`write_object` needs (frame o unless noted)."""

    object_id: str
    source: Path
    source_sha256: str
    scale: float
    V_o: np.ndarray
    F_o: np.ndarray
    parts: list[tuple[np.ndarray, np.ndarray]]
    T_o_file: np.ndarray  # x_o = R (scale x_file) + t
    mass: MassProperties  # in o (centre of mass at the origin)
    mass_kg: float
    density_kg_m3: float | None  # None: mass given
    friction: float
    extent_m: tuple[float, float, float]
    width_m: float
    resting: list[RestingPose]
    symmetry: SymmetryResult
    repair: RepairReport


@dataclass(frozen=True)
class AddResult:
    """What ``objects add`` wrote and found."""

    prepared: PreparedObject
    toml_path: Path
    database_path: Path
    n_grasps: int
    usable: list[UsableCount]  # per resting pose, in the order of prepared.resting
    warnings: list[str]
