# SPDX-License-Identifier: Apache-2.0
from glob import glob

from setuptools import find_packages, setup

package_name = 'pegflex_model'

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
    description='Mesh geometry, beam models, NURBS surfaces and feature vectors.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'deformation_node = pegflex_model.deformation_node:main',
            'feature_node = pegflex_model.feature_node:main',
            'validate = pegflex_model.validate:main',
        ],
    },
)
