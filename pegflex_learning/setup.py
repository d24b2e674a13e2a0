# SPDX-License-Identifier: Apache-2.0
from glob import glob

from setuptools import find_packages, setup

package_name = 'pegflex_learning'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'benchmarks']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/benchmarks', glob('benchmarks/*.py')),
        ('share/' + package_name + '/data', glob('data/*.npz')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pegflex developers',
    maintainer_email='dev@pegflex.invalid',
    description='Compound KDE over (control point, features), experience store, density_server.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'density_server = pegflex_learning.density_server:main',
            'density_tool = pegflex_learning.density_tool:main',
        ],
    },
)
