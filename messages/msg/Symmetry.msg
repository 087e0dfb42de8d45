# Symmetry of a rigid object model, stated in its object frame o.
# NONE: none. DISCRETE: T_bo @ S looks the same as T_bo for every S in transforms.
# CONTINUOUS: any rotation about axis (a unit vector in o, through the origin of o) is a
# symmetry too; transforms then holds the extra discrete ones (e.g. a cylinder's end flip).
# transforms never holds the identity; axis is (0, 0, 0) unless kind is CONTINUOUS.
uint8 NONE = 0
uint8 DISCRETE = 1
uint8 CONTINUOUS = 2
uint8 kind
geometry_msgs/Vector3 axis
geometry_msgs/Pose[] transforms
