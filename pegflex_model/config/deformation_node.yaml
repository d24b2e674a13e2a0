deformation_node:
  ros__parameters:
    model: auto
    nurbs_degree_u: 3
    nurbs_degree_v: 2
    nurbs_count_u: 8
    nurbs_count_v: 4
    centerline_samples: 51
    section_samples: 41
    default_pitch: 0.0
