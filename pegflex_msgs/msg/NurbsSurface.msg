# A tensor-product NURBS surface S(u, v), u along the object (0 = clamp line, 1 = tip),
# v across its width. Control points are stored row-major: index = i * count_v + j.

uint32 degree_u
uint32 degree_v
float64[] knots_u                 # [-] clamped knot vector, length count_u + degree_u + 1
float64[] knots_v                 # [-] clamped knot vector, length count_v + degree_v + 1
uint32 count_u
uint32 count_v
geometry_msgs/Point[] control_points   # [m] count_u * count_v points, frame of the enclosing message
float64[] weights                 # [-] count_u * count_v positive weights
