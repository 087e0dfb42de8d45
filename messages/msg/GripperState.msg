# Gripper state from the robot driver. width_m: total finger opening (m).
std_msgs/Header header
float64 width_m
float64 force_n
bool contact
bool stalled
bool moving
