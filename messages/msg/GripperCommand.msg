# Move both fingers to a total opening width (m) with a force limit (N).
std_msgs/Header header
float64 width_m
float64 max_force_n
