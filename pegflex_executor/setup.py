# SPDX-License-Identifier: Apache-2.0
from glob import glob

from setuptools import find_packages, setup

package_name = 'pegflex_executor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pegflex developers',
    maintainer_email='dev@pegflex.invalid',
    description='Insertion trajectories, the coordinator, MCAP recording, replay and redrive.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'trajectory_node = pegflex_executor.trajectory_node:main',
            'coordinator = pegflex_executor.coordinator_node:main',
            'recorder = pegflex_executor.recorder_node:main',
            'replay = pegflex_executor.replay_node:main',
            'recover = pegflex_executor.recover:main',
            'redrive = pegflex_executor.redrive:main',
        ],
    },
)
