# SPDX-License-Identifier: Apache-2.0
"""
The cell as separate processes (ROS install): the same nodes and the same YAML as `cell`.

    ros2 launch pegflex_bringup cell.launch.py objects:="['strip_40','strip_60','strip_80']"
    ros2 launch pegflex_bringup cell.launch.py store_path:=/path/experiences.sqlite record:=true

store_path '' serves the shipped dataset (pegflex_learning's data/paper_strips.npz imported into
a cache store, exactly as the one-process `cell` does). launch and launch_ros are not on PyPI: on
the embedded path use `ros2run pegflex_bringup cell`.

Fails safe:
- every launch argument is checked (pegflex_bringup.launch_args) and the store prepared before
  the first node action is returned: a refused launch prints one message naming each bad
  argument, its value and what is allowed, exits 1 and has started nothing;
- every node is required (the cell cannot work without any one of them, and none of them ends
  on its own): each has an ``on_exit`` that logs which node exited and emits ``Shutdown``, so a
  node that exits for any reason (a crash, a SIGKILL, a refused start) ends the launch, which
  stops the others (SIGINT, then SIGTERM and SIGKILL after launch's sigterm/sigkill timeouts)
  instead of leaving them running.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _required(package: str, executable: str, parameters: list) -> Node:
    def ended(event, context):
        if context.is_shutdown:
            return None  # the launch ends anyway (SIGINT, or another node ended it)
        reason = (f'{executable} exited (code {event.returncode}): every node of the cell is '
                  'required, the cell is stopped')
        return [LogInfo(msg=reason), Shutdown(reason=reason)]
    return Node(package=package, executable=executable, parameters=parameters,
                output='screen', on_exit=ended)


def _nodes(context):
    # Everything that can refuse the launch runs here, before any node action exists.
    from pegflex_bringup.launch_args import ARGUMENTS, check_launch_arguments
    from pegflex_bringup.layout import NODES, scan_readers
    from pegflex_bringup.store import prepare_store, share_file
    from pegflex_learning.shipped import dataset_path
    args = check_launch_arguments({name: LaunchConfiguration(name).perform(context)
                                   for name in ARGUMENTS})
    config = share_file('config', 'cell.yaml')
    store = prepare_store(args.store_path, args.dataset or dataset_path())
    actions = []
    for package, executable in NODES:
        params = [config]
        if executable == 'density_server':
            params.append({'store_path': store})
        if executable == 'scanner':
            if args.record:  # no scan before the recorder listens too (cell.yaml: the readers)
                params.append({'wait_for_nodes': scan_readers(True)})
            if args.objects:
                params.append({'objects': args.objects})
        actions.append(_required(package, executable, params))
    if args.record:
        actions.append(_required('pegflex_executor', 'recorder', [config]))
    return actions


def generate_launch_description() -> LaunchDescription:
    from pegflex_bringup.launch_args import ARGUMENTS
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description)
         for name, (default, description) in ARGUMENTS.items()]
        + [OpaqueFunction(function=_nodes)])
