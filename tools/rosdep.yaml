# rosdep keys of pegflex's pip-only dependencies: the PyPI packages rosdistro has no key for
# (test/rosdep_keys.txt says where that was checked). Added to rosdep as a source of its own
# (README, "ROS install path"):
#   echo "yaml file://$PWD/tools/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-pegflex.list
#   rosdep update
# so every import stays declared in its package.xml and `rosdep install` resolves every key.
# The versions: requirements.txt's (PIP_CONSTRAINT=requirements.txt in the README's commands);
# test/test_packages.py checks that each package below is pinned there.
python3-mcap-pip:
  ubuntu:
    pip:
      packages: [mcap]
python3-zstandard-pip:
  ubuntu:
    pip:
      packages: [zstandard]
python3-rosbags-pip:
  ubuntu:
    pip:
      packages: [rosbags]
python3-dask-pip:
  ubuntu:
    pip:
      packages: [dask]
python3-distributed-pip:
  ubuntu:
    pip:
      packages: [distributed]
python3-ngsolve-pip:
  ubuntu:
    pip:
      packages: [ngsolve]
python3-manifold3d-pip:
  ubuntu:
    pip:
      packages: [manifold3d]
