# Fused pose of one object from the factor-graph back end.
# header.stamp: sim time of the newest fused observation; header.frame_id: "base".
# pose: T_bo with its marginal covariance (ROS convention, see PoseObservation.msg).
uint8 COVARIANCE_OK = 0
uint8 COVARIANCE_UNAVAILABLE = 1
std_msgs/Header header
string object_id
geometry_msgs/PoseWithCovariance pose
uint8 covariance_status
string status_reason
# Pose epoch: increments when the object may have moved (e.g. after a grasp attempt), and when the
# estimate switched to another of its near-symmetric hypotheses (below): the pose jumped.
uint32 epoch
uint32 observations_fused
uint32 observations_rejected
# The object's declared symmetry: the estimate is defined modulo it.
posegrasp_msgs/Symmetry symmetry
# The part of pose.covariance due to the cameras' calibration (same convention, row-major 6x6;
# empty when the back end does not separate it). Each camera's calibration error is one offset
# shared by all its frames, so this part stays as observations are fused while the rest shrinks:
# the estimate drifts only within (covariance - calibration_covariance) from one update to the next.
float64[] calibration_covariance
# Live hypotheses of a near-symmetric object (an upside-down lego brick, a mug spun about its axis):
# the other poses T_bo (frame "base") it may be in, hypothesis_probabilities[k] the probability of
# hypothesis_poses[k] and probability that of pose, from the evidence of every fused observation's
# scores (estimator/backend/hypotheses.py). Only hypotheses above the back end's floor are listed,
# so the probabilities sum to at most 1. probability 1 and both arrays empty when there are none.
float64 probability
geometry_msgs/Pose[] hypothesis_poses
float64[] hypothesis_probabilities
