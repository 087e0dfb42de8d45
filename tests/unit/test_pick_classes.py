"""The failure class of "no grasp left", from the selection's rejection counts."""

from __future__ import annotations

from grasp_executor.planner import failure_class_of


def test_paths_failing_beat_uncertainty_beat_kinematics():
    # a grasp that reached the path checks had passed P(success): planning is what failed
    assert failure_class_of({"estimate_too_uncertain": 16, "transit_no_plan": 69}) == "no_plan"
    assert failure_class_of({"approach_path_infeasible": 1, "ik_grasp_failed": 9}) == "no_plan"
    assert failure_class_of({"estimate_too_uncertain": 3, "ik_grasp_failed": 40}) == "too_uncertain"
    assert failure_class_of({"pregrasp_in_collision": 5, "approach_from_below": 2}) == "unreachable"
    assert failure_class_of({}) == "unreachable"
