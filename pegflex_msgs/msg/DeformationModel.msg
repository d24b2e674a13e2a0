# The predicted sag of a grasped object under gravity.
# Frame gripper: origin on the clamp line where the free part of the object starts,
# x along the undeformed object toward its tip, z up at pitch 0.

string EULER_BERNOULLI = "euler_bernoulli"
string ELASTICA = "elastica"
string TIMOSHENKO = "timoshenko"

std_msgs/Header header            # frame_id "gripper"
string object_id
string beam_model                 # euler_bernoulli | elastica | timoshenko (the model actually used)
float64 length                    # [m] whole object length
float64 free_length               # [m] length - grasp_depth, the cantilevered part
float64 grasp_depth               # [m] held between the jaws, from the grasped end (length - free_length)
string grasp_end                  # the scan's grasp_end as modelled: heavier | min_x | max_x | point
geometry_msgs/Pose scan_pose      # frame gripper in the scan's mesh frame (header of the ScannedObject): places the scanned mesh as the model did
float64 thickness                 # [m] extent along the bending axis (z of frame gripper)
float64 width                     # [m] extent across (y of frame gripper)
float64 slenderness               # [-] free_length / sqrt(I / A) at the clamp
float64 pitch                     # [rad] gripper pitch the model was computed for (> 0 raises the tip)
float64 tip_deflection            # [m] downward displacement of the tip in frame gripper, downward positive
float64 tip_angle                 # [rad] slope of the tip in frame gripper, < 0 when it points down;
                                  # the tip is level in frame cell when pitch + tip_angle = 0
float64[] centerline_x            # [m] deformed neutral axis, frame gripper, from the clamp (0) to the tip
float64[] centerline_z            # [m] same samples, z
float64[] section_s               # [m] arc length from the clamp line of the section samples below
float64[] section_area            # [m^2] cross-section area A(s) at section_s
float64[] section_inertia         # [m^4] second moment of area I(s) about the neutral axis (bending in z)
float64[] section_width           # [m] real extent across (y of frame gripper) of each section at section_s,
                                  # from the mesh's slices (empty: not known; what a simulator's collision
                                  # body takes, where sqrt(12 I / A) would make a round cable 13 % thinner)
float64[] section_thickness       # [m] real extent along z of frame gripper of each section at section_s
NurbsSurface undeformed           # [m] bottom surface S_u, frame gripper
NurbsSurface deformed             # [m] bottom surface S_d, frame gripper (same knots and weights as S_u)
Material material

# The scan's quality verdict (issue #12), filled by deformation_node: what the mesh was and how
# its sections were found (README "Your own parts").
string section_method             # slice: closed, smooth mesh, exact slices | slice_closed: open
                                  # smooth mesh (unseen underside, holes), section chains closed by
                                  # straight segments | robust: noisy scan, band-averaged areas,
                                  # thicknesses from each face's pieces, ends where the area falls
                                  # to half
bool scan_watertight              # no open edge: every edge shared by >= 2 triangles
uint32 scan_open_edges            # edges used by one triangle only (holes, an unseen underside)
float64 scan_fill                 # [-] volume over the bounding box (robust box for a noisy scan)
float64 scan_section_variation    # [-] std / mean of section_area along the free length
float64 scan_noise                # [m] estimated vertex noise sigma (0 unless section_method robust)
float64 scan_on_support           # [-] fraction of the stations whose bottom is the ScannedObject's support plane; -1: none given; 0: given but not used (scan_verdict says why)
string scan_verdict               # one line summarising the above
