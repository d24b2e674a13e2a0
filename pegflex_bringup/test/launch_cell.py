# SPDX-License-Identifier: Apache-2.0
"""
Run a launch file with launch's own LaunchService, as ``ros2 launch FILE ARG:=VALUE ...`` does.

``python launch_cell.py FILE [NAME:=VALUE ...]``; the exit code is LaunchService.run()'s. For
tests on a ROS install without the ros2 command line (ros2launch) on PATH.
"""

import sys

from launch import LaunchDescription, LaunchService
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource


def main(argv) -> int:
    """Include FILE with the NAME:=VALUE arguments and run it until it ends."""
    path, pairs = argv[0], argv[1:]
    arguments = [tuple(pair.split(':=', 1)) for pair in pairs]
    service = LaunchService(argv=pairs)
    service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
        PythonLaunchDescriptionSource(path), launch_arguments=arguments)]))
    return service.run()


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
