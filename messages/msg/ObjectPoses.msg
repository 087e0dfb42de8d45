# Poses of named objects in header.frame_id ("base"); used for sim/truth only.
std_msgs/Header header
string[] object_ids
geometry_msgs/Pose[] poses
