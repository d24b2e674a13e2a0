# SPDX-License-Identifier: Apache-2.0
"""Install layout of pegflex_lab: metadata, modules and executables are in setup.cfg."""
from glob import glob

from setuptools import setup

NAME = 'pegflex_lab'

setup(data_files=[
    ('share/ament_index/resource_index/packages', ['resource/' + NAME]),
    ('share/' + NAME, ['package.xml']),
    ('share/' + NAME + '/data/meshes', glob('data/meshes/*.stl')),
])
