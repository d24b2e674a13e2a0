# The one definition of the cell's geometry, read by pegflex_executor (trajectories) and
# pegflex_sim (the pybullet world). Frame cell: origin on the table top at the arm's base,
# x toward the plate and through the hole (insertion direction), z up (REP 103). SI units.
cell_geometry:
  hole_x: 0.60             # [m] x of the plate's front face (the side the object enters)
  hole_z: 0.35             # [m] height of the hole centre
  hole_y: 0.0              # [m] lateral position of the hole centre
  hole_height: 0.014       # [m] opening along z
  hole_width: 0.030        # [m] opening along y
  plate_thickness: 0.005   # [m] along x
  plate_height: 0.30       # [m] along z, centred on the hole
  plate_width: 0.30        # [m] along y, centred on the hole
  arm_base_x: 0.0          # [m] robot base in frame cell
  arm_base_z: 0.0          # [m]
  arm_base_y: -0.4         # [m] robot base beside the insertion plane (y = hole_y), so the
                           # hand reaches across it; the planner works in the plane, the
                           # simulator places the Panda here
