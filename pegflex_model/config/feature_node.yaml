feature_node:
  ros__parameters:
    grid_u: 5
    grid_v: 3
