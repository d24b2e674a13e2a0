# Defaults of the scanner node (the code defaults are the same).
scanner:
  ros__parameters:
    objects: [strip_40, strip_60, strip_80]   # catalogue names or mesh files (STL, OBJ, PLY)
    folder: ''               # a folder whose meshes join the queue
    period: 0.0              # [s] between scans; 0 = only on request (/pegflex/scan_next)
    loop: false              # start the queue again when done
    noise: 0.0               # [m] sigma of the Gaussian vertex noise
    seed: 0                  # seed of the noise
    frame_id: scanner        # frame of the mesh vertices
    wait_for_subscriber: true   # periodic scans start once /pegflex/scan has a subscriber
