# One object as the 3D scanner saw it on the conveyor.

std_msgs/Header header            # frame of the mesh vertices (any rigid frame; the model finds the axes)
string object_id                  # unique per physical object
shape_msgs/Mesh mesh              # [m] closed triangle mesh of the object
Material material
float64 grasp_depth               # [m] length held between the jaws, measured from the grasped end (>= 0, < length)
string grasp_end                  # the end the jaws hold: heavier (or empty: the heavier half) | min_x | max_x (the end toward the mesh frame's -x / +x) | point
geometry_msgs/Point grasp_point   # [m] frame header: with grasp_end point, the end nearer this point is held
