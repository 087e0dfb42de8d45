# Unknown obstacles one camera's front end sees: clusters of depth points above the table that no
# registered object model explains (estimator/frontend/obstacles.py), each a box standing on the
# table. header.stamp: sim time of the depth frame; header.frame_id: "base".
# boxes[k]: the centre and axes of box k in "base" (its z along base z); sizes[k]: its edge
# lengths (m) along the box's x, y, z; point_counts[k]: the depth points behind it. No boxes: the
# camera saw nothing unexplained in that frame. At most 64 boxes, every size in [0, 5] m.
std_msgs/Header header
string camera_id
geometry_msgs/Pose[] boxes
geometry_msgs/Vector3[] sizes
uint32[] point_counts
