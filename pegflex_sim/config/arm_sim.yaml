# Defaults of the arm_sim node (the code defaults are the same).
arm_sim:
  ros__parameters:
    mode: kinematic          # kinematic (beam angles per pitch, the paper's simulator) | dynamic (springs)
    links: 20                # revolute joints of the object chain
    real_time_factor: 1.0    # 1 = real time, 0 = as fast as possible
    camera: false            # publish /pegflex/camera/image_raw (sensor_msgs/Image, rgb8, 160x120)
    camera_rate: 1.0         # [Hz] while the arm or the object moves; one image when it stops
    state_rate: 20.0         # [Hz] /joint_states and /pegflex/markers while something moves
    idle_state_rate: 1.0     # [Hz] the same while nothing moves
    feedback_rate: 20.0      # [Hz] most action feedback messages a second (and the last pose)
    geometry_file: ''        # '' = pegflex_common's config/cell_geometry.yaml (plate, hole
                             # and the arm base: arm_base_x, arm_base_y, arm_base_z)
    gui: false               # pybullet GUI instead of DIRECT
    # Speeds a goal may ask for, checked per step as finite differences before the arm moves
    # (faster goals end INVALID_GOAL): 1.5 x the planner's defaults (trajectory_node.yaml).
    max_linear_speed: 0.075  # [m/s] norm of (dx, dz) / dt; the planner's max_linear_speed 0.05
    max_angular_speed: 0.75  # [rad/s] |dpitch| / dt; the planner's max_angular_speed 0.5
