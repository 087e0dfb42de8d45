# One registration result of the ICP front end: the pose of an object in a camera.
# header.stamp: sim time of the depth frame; header.frame_id: the camera optical frame.
# Covariances follow geometry_msgs/PoseWithCovariance: row-major 6x6 over
# [x, y, z, rx, ry, rz] — position error and small rotation error about the axes of
# the pose's parent frame (here the camera frame, resp. "base" for camera_pose).
std_msgs/Header header
string object_id
string camera_id
# T_co: object pose in the camera optical frame, with its covariance.
geometry_msgs/PoseWithCovariance pose
# T_bc used for this frame (camera pose in "base") and the covariance of the errors every frame
# of this camera shares: its calibration, plus the part of this view's registration error that the
# next frames of the same view repeat (front end covariance.systematic_fraction). The back end
# fuses it as one offset per camera_id.
geometry_msgs/PoseWithCovariance camera_pose
# ICP quality: inlier fraction of the scene points [0, 1], inlier RMSE (m),
# number of correspondences, number of scene points registered.
float64 fitness
float64 inlier_rmse_m
uint32 correspondences
uint32 points_used
# The object model's declared symmetry: T_co and T_co @ S are the same observation.
posegrasp_msgs/Symmetry symmetry
# Weak directions: unit 6-vectors in the convention of pose.covariance ([x, y, z, rx, ry, rz],
# camera frame), flattened K x 6 row-major, along which this frame's geometry barely constrains
# the pose (information eigenvalue below the front end's threshold, e.g. the in-plane slide of a
# single visible face). pose.covariance along them is the weak-axis prior, not a measurement.
float64[] weak_directions
# Unit-free min/max eigenvalue ratio of the registration information (rotation scaled by the
# model's half-diagonal) and the fraction [0, 1] of the model's visible surface the depth confirms.
float64 info_eig_ratio
float64 view_support
# Near-symmetric alternatives (messages/near_symmetry.py: a lego brick upside down, a mug spun
# about its axis): other poses T_co of the object in this camera frame, each refined on this
# frame's points and scored like pose. score (nats): the log-likelihood of the depth image in the
# pose's pixel window under the camera's ray error model (estimator/frontend/hypotheses.py), so the
# difference between alternative_scores[k] and score is the log-likelihood ratio of
# alternative_poses[k] against pose. Every alternative is reported, however poorly it scores.
# score 0 and both arrays empty when the model has no near-symmetry; at most 16 alternatives.
float64 score
geometry_msgs/Pose[] alternative_poses
float64[] alternative_scores
