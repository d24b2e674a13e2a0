# SPDX-License-Identifier: Apache-2.0
"""
The `make demo` job: what the workspace can show today.

It grows with the packages: for now it checks the embedded ROS 2 workspace end to end (rclpy,
the pegflex_msgs contract and every installed executable, found through the ament index).
"""

import os
import sys

from ament_index_python.packages import get_packages_with_prefixes


def main() -> int:
    import rclpy
    from pegflex_msgs.action import ExecuteInsertion
    from pegflex_msgs.srv import GetControlPoint
    print(f'rclpy from {os.path.dirname(rclpy.__file__)}, '
          f"RMW {os.environ.get('RMW_IMPLEMENTATION', 'default')}")
    print(f'pegflex_msgs: {GetControlPoint.__name__}, {ExecuteInsertion.__name__} importable')
    for package, prefix in sorted(get_packages_with_prefixes().items()):
        if not package.startswith('pegflex'):
            continue
        libdir = os.path.join(prefix, 'lib', package)
        exes = sorted(os.listdir(libdir)) if os.path.isdir(libdir) else []
        print(f"{package:18s} {prefix}  executables: {' '.join(exes) or '-'}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
