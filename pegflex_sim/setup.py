# SPDX-License-Identifier: Apache-2.0
from glob import glob

from setuptools import find_packages, setup

package_name = 'pegflex_sim'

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
    description='The simulated cell: pybullet world, peg chain, plate, arm, gripper, scanner.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'arm_sim = pegflex_sim.arm_sim_node:main',
            'scanner = pegflex_sim.scanner_node:main',
        ],
    },
)
