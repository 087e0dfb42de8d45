"""Configuration of the factor-graph back end (units in names)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BackendConfig"]


@dataclass(frozen=True)
class BackendConfig:
    # Robust kernel on each observation factor: "none", "huber" or "cauchy".
    # k is in units of the whitened residual norm (sigma).
    robust_kernel: str = "cauchy"
    kernel_k: float = 3.0
    # iSAM2 relinearization: forced every update (DESIGN.md: the default 0.1/10
    # leaves a robust kernel stuck after an early outlier).
    relinearize_threshold: float = 0.0
    relinearize_skip: int = 1
    # Chi-square gate on each new observation's innovation (6 dof), applied once
    # the epoch has at least gate_min_fused observations.
    gate_probability: float = 0.999
    gate_min_fused: int = 3
    # After this many consecutive gated observations that agree with each other the
    # object is taken to have moved: a new pose epoch starts.
    epoch_after_consistent_rejects: int = 4
    # Random-walk between consecutive epochs (loose: the object may have moved anywhere
    # in the workspace).
    epoch_walk_sigma_t_m: float = 0.5
    epoch_walk_sigma_r_rad: float = 3.0
    # Executor states during which the executor's object is being moved: its observations
    # are not fused; the first other state afterwards opens a new pose epoch.
    moving_states: tuple[str, ...] = ("lifting", "placing")
    # How often (sim s) the estimate of every object is republished without new data (0 = never).
    republish_period_s: float = 1.0

    def __post_init__(self) -> None:
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise ValueError(f"robust_kernel must be none, huber or cauchy, got {self.robust_kernel!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError("gate_probability must be in (0.5, 1)")
        if self.kernel_k <= 0 or self.epoch_after_consistent_rejects < 1:
            raise ValueError("kernel_k must be > 0 and epoch_after_consistent_rejects >= 1")
