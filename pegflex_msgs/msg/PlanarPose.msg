# A gripper pose in the insertion plane (x-z of frame cell).
# Pitch is a rotation about -y of frame cell: pitch > 0 raises the tip (the gripper's x axis
# turns toward +z). The 3-D orientation is the quaternion (w, x, y, z) =
# (cos(pitch/2), 0, -sin(pitch/2), 0).

float64 x                         # [m] frame cell, toward and through the hole
float64 z                         # [m] frame cell, up
float64 pitch                     # [rad] > 0 raises the tip
