"""Configuration of the front end's near-symmetric hypotheses (``[frontend.advanced.hypotheses]``;
the method is :mod:`estimator.frontend.hypotheses`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from messages.near_symmetry import (
    SCORE_PIXELS_PER_SAMPLE,
    SCORE_SIGMA_FLOOR_M,
    SCORE_TRUNCATION_SIGMA,
    NearSymmetryConfig,
)

__all__ = ["HypothesisConfig"]


@dataclass(frozen=True)
class HypothesisConfig:
    """Near-symmetric hypotheses (``[frontend.advanced.hypotheses]``, module docstring).

    ``enabled``: refine and score the alternatives of models with near-symmetries (models without
    any cost nothing); at most ``max_alternatives`` per frame, best-detected first.
    ``near_symmetry``: the detection (:class:`messages.near_symmetry.NearSymmetryConfig`).
    Score: residuals truncated at ``truncation_sigma``, sigma floored at
    ``score_sigma_floor_m`` (m), the pixel sum divided by ``pixels_per_sample``. A refined
    alternative within ``distinct_rot_deg`` (modulo the declared symmetry) and
    ``distinct_t_m`` of the primary or of an earlier alternative fell back into its basin: not
    reported. Two poses whose scores differ by less than ``close_margin_nats`` are within the noise
    of each other (:attr:`Alternative.close`).

    Measured (simulator renderer, 320x240, default depth noise, tracking from the true pose, 20
    noise draws of each view): the spread (std) of the score difference between a pose and a
    near-symmetric alternative that the view barely separates is 0.65-0.70 nats for a 40 x 41.5 mm
    prism's quarter turn (mean -1.1 to -2.1 at three yaws) and 0.66-2.2 for the mug's +-45/+-90 deg
    spins seen from the side with the handle behind it (mean -0.9 to -3.1), with
    ``pixels_per_sample`` 30; views that separate the hypotheses give -8 to -27 (mug, handle in
    view, std 0.4-1.7) and -25 / -51 (lego from the fixed camera / from above, std 1.3-3.0). 30
    pixels per sample puts the spread of the barely separated pairs near one nat (at 1 the
    pixel-sum would call a 1.5 mm difference of widths decisive: in the simulator it is, but
    disparity quantisation, lateral edge noise and the model's own error are shared by
    neighbouring pixels on a real camera), so the difference reads as a conservative
    log-likelihood ratio; ``close_margin_nats`` 3 is three such spreads.
    """

    enabled: bool = True
    near_symmetry: NearSymmetryConfig = field(default_factory=NearSymmetryConfig)
    max_alternatives: int = 8
    # the refinement of an alternative (it starts close): the ICP schedule's last stage with at most
    # these iterations on at most these points, then at most these ray steps
    refine_icp_iterations: int = 10
    refine_source_points: int = 1000
    refine_ray_iterations: int = 2
    truncation_sigma: float = SCORE_TRUNCATION_SIGMA
    score_sigma_floor_m: float = SCORE_SIGMA_FLOOR_M
    pixels_per_sample: float = SCORE_PIXELS_PER_SAMPLE
    table_tolerance_m: float = 0.003
    distinct_rot_deg: float = 10.0
    distinct_t_m: float = 0.005
    close_margin_nats: float = 3.0

    def __post_init__(self) -> None:
        if min(self.refine_icp_iterations, self.refine_source_points) < 1 or self.refine_ray_iterations < 0:
            raise ValueError(
                "hypotheses.refine_icp_iterations and refine_source_points must be >= 1 and "
                f"refine_ray_iterations >= 0, got {self.refine_icp_iterations}, {self.refine_source_points}, "
                f"{self.refine_ray_iterations}"
            )
        if not 0 <= self.max_alternatives <= 16:
            raise ValueError(f"hypotheses.max_alternatives must be in 0..16, got {self.max_alternatives}")
        for name in (
            "truncation_sigma",
            "score_sigma_floor_m",
            "pixels_per_sample",
            "distinct_rot_deg",
            "distinct_t_m",
            "close_margin_nats",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"hypotheses.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.table_tolerance_m >= 0:
            raise ValueError(f"hypotheses.table_tolerance_m must be >= 0, got {self.table_tolerance_m!r}")
