# Feature vector of an object (paper eq. 7-8): norms of S_u - S_d on a regular grid_u x grid_v
# grid over (u, v), divided by the free length, so the values are dimensionless.

std_msgs/Header header
string object_id
float64[] values                  # [-] grid_u * grid_v values, row-major (u outer, v inner)
uint32 grid_u
uint32 grid_v
float64 length                    # [m] free length used to normalise the values
