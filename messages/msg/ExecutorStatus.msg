# State of the grasp executor. header.frame_id: "base".
std_msgs/Header header
# e.g. waiting_for_estimate, planning, pregrasp, approach, closing, lifting,
# checking, succeeded, failed, aborted
string state
uint32 attempt
string object_id
string grasp_id
# Chosen grasp T_bg in "base" (identity when none is chosen yet).
geometry_msgs/Pose grasp_pose
# Failure class of the last attempt (missed, slipped, unreachable, no_plan,
# too_uncertain, ...) and a human-readable reason; empty when none.
string last_error
string detail
