# SPDX-License-Identifier: Apache-2.0
from glob import glob

from setuptools import find_packages, setup

package_name = 'pegflex_lab'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['py.typed', 'study_template.md', 'paper_report_template.md']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/data/meshes', glob('data/meshes/*.stl')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pegflex developers',
    maintainer_email='dev@pegflex.invalid',
    description='The experiments, ROS-free: the sweep, the stand-ins (incl. the FEM truth), '
                'the evaluation, the study and the paper report.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'evaluate = pegflex_lab.evaluation:main',
            'report = pegflex_lab.paper_report:main',
            'study = pegflex_lab.study_run:main',
            'sweep = pegflex_lab.sweep:main',
        ],
    },
)
