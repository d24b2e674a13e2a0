# SPDX-License-Identifier: Apache-2.0
"""
The cell as separate processes (ROS install): the same nodes and the same YAML as `cell`.

    ros2 launch pegflex_bringup cell.launch.py objects:="['strip_40','strip_60','strip_80']"
    ros2 launch pegflex_bringup cell.launch.py store_path:=/path/experiences.sqlite record:=true

store_path '' serves the shipped dataset (pegflex_learning's data/paper_strips.npz imported into
a cache store, exactly as the one-process `cell` does). launch and launch_ros are not on PyPI: on
the embedded path use `ros2run pegflex_bringup cell`.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

# (package, executable) of every node; the one-process cell composes the same list.
NODES = [
    ('pegflex_model', 'deformation_node'),
    ('pegflex_model', 'feature_node'),
    ('pegflex_learning', 'density_server'),
    ('pegflex_executor', 'trajectory_node'),
    ('pegflex_sim', 'arm_sim'),
    ('pegflex_executor', 'coordinator'),
    ('pegflex_sim', 'scanner'),
]


def _nodes(context):
    from pegflex_bringup.store import prepare_store, share_file
    from pegflex_learning.shipped import dataset_path
    config = share_file('config', 'cell.yaml')
    dataset = LaunchConfiguration('dataset').perform(context) or dataset_path()
    store = prepare_store(LaunchConfiguration('store_path').perform(context), dataset)
    objects = LaunchConfiguration('objects').perform(context)
    actions = []
    for package, executable in NODES:
        params = [config]
        if executable == 'density_server':
            params.append({'store_path': store})
        if executable == 'scanner' and objects:
            params.append({'objects': [o.strip(" '\"") for o in objects.strip('[]').split(',')
                                       if o.strip(" '\"")]})
        actions.append(Node(package=package, executable=executable, parameters=params,
                            output='screen'))
    actions.append(Node(package='pegflex_executor', executable='recorder', output='screen',
                        parameters=[config], condition=IfCondition(LaunchConfiguration('record'))))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('objects', default_value='',
                              description="scanner queue, e.g. \"['strip_40','strip_80']\""),
        DeclareLaunchArgument('store_path', default_value='',
                              description="experience store; '' = the shipped dataset"),
        DeclareLaunchArgument('dataset', default_value='',
                              description='dataset imported when store_path is empty'),
        DeclareLaunchArgument('record', default_value='false',
                              description='also record the cell to MCAP'),
        OpaqueFunction(function=_nodes),
    ])
