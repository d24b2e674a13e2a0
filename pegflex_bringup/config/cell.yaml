# The cell's parameters, one ros__parameters section per node (read by `cell` and by
# launch/cell.launch.py). Command-line -p values win over this file. Floats need a decimal point.
cell:
  ros__parameters:
    store_path: ''           # experience store to serve; '' = the shipped dataset below
    dataset: ''              # '' = share/pegflex_learning/data/paper_strips.npz
    record: false            # also run the recorder
    shutdown_timeout: 5.0    # [s] on SIGINT, longest wait for the callbacks in flight
scanner:
  ros__parameters:
    objects: [strip_40, strip_60, strip_80]   # catalogue names or mesh files (STL, OBJ, PLY)
    period: 0.5              # [s] between scans (0 = only on request, /pegflex/scan_next)
    loop: false
    noise: 0.0               # [m] vertex noise
    # no scan until these nodes subscribe to /pegflex/scan (cell and cell.launch.py add the
    # recorder when recording: pegflex_bringup/layout.py)
    wait_for_nodes: [deformation_node, coordinator]
deformation_node:
  ros__parameters:
    model: auto
feature_node:
  ros__parameters:
    grid_u: 5
    grid_v: 3
density_server:
  ros__parameters:
    sigma_p: 0.05
    sigma_o: 0.05
    weighting: clearance
    sparse: false
trajectory_node:
  ros__parameters:
    standoff: 0.25           # [free lengths]
    insertion_depth: 0.5     # [free lengths]
arm_sim:
  ros__parameters:
    mode: kinematic          # kinematic | dynamic
    links: 20
    real_time_factor: 0.0    # as fast as possible
    camera: false
coordinator:
  ros__parameters:
    service_timeout: 10.0    # [s]
    insert_timeout_margin: 60.0   # [s]
    online_learning: false
    experience_source: sim
    arm_backend: action      # action | joint_trajectory (README: a real arm under ros2_control)
recorder:
  ros__parameters:
    output: ''               # '' = pegflex_<UTC time>.mcap in the working directory
    flush_period: 1.0        # [s]
