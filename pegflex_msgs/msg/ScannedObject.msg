# One object as the 3D scanner saw it on the conveyor.

std_msgs/Header header            # frame of the mesh vertices (any rigid frame; the model finds the axes)
string object_id                  # unique per physical object
shape_msgs/Mesh mesh              # [m] closed triangle mesh of the object (or empty, with the packed fields below)
float64[] mesh_vertices           # [m] the mesh packed (dense scans: no Python object per vertex): x, y, z of each vertex in turn; when non-empty it is the mesh, and `mesh` must be empty
uint32[] mesh_triangles           # with mesh_vertices: three vertex indices (0-based) per triangle
Material material
float64 grasp_depth               # [m] length held between the jaws, measured from the grasped end (>= 0, < length)
string grasp_end                  # the end the jaws hold: heavier (or empty: the heavier half) | min_x | max_x (the end toward the mesh frame's -x / +x) | point
geometry_msgs/Point grasp_point   # [m] frame header: with grasp_end point, the end nearer this point is held
geometry_msgs/Point support_point # [m] frame header: a point of the plane the object lies on (the conveyor the scanner knows), with support_normal
geometry_msgs/Vector3 support_normal  # that plane's normal, pointing into the object; zero (the default): no plane known. A noisy scan's bottom is taken from it where its own bottom agrees (DeformationModel scan_on_support)
