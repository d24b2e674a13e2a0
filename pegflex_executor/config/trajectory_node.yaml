# Defaults of trajectory_node (equal to the code defaults of TrajectoryLimits).
# ros2 run pegflex_executor trajectory_node --ros-args --params-file <this file>
# Floats are written with a decimal point: [1, 2] / 1 would load as integers.
trajectory_node:
  ros__parameters:
    cell_geometry_file: ''          # '' = pegflex_common's config/cell_geometry.yaml
    frame_id: cell
    beam_model: ''                  # '' = the request's beam_model (auto when empty)
    max_linear_speed: 0.05          # [m/s] gripper speed in x-z
    max_angular_speed: 0.5          # [rad/s]
    max_linear_acceleration: 0.25   # [m/s^2]
    max_angular_acceleration: 2.5   # [rad/s^2]
    max_position_step: 0.0005       # [m] between consecutive poses
    max_pitch_step: 0.008726646259971648   # [rad] 0.5 degree between consecutive poses
    min_poses: 10
    max_poses: 100000
    min_duration: 0.1               # [s]
    standoff: 0.25                  # [free lengths] tip in front of the hole centre at P0
    insertion_depth: 0.5            # [free lengths] tip behind the plate front face at P1
    gripper_clearance: 0.005        # [m] gripper in front of the plate front face
    max_pitch: 1.3962634015954636   # [rad] 80 degrees
    max_reach: 0.855                # [m] from the arm base, in 3-D (the Franka Panda's reach)
    min_z: 0.0                      # [m] table top
