# SPDX-License-Identifier: Apache-2.0
"""Install layout of pegflex_learning: metadata, modules and executables are in setup.cfg."""
from glob import glob

from setuptools import setup

NAME = 'pegflex_learning'

setup(data_files=[
    ('share/ament_index/resource_index/packages', ['resource/' + NAME]),
    ('share/' + NAME, ['package.xml']),
    ('share/' + NAME + '/config', glob('config/*.yaml')),
    ('share/' + NAME + '/benchmarks', glob('benchmarks/*.py')),
    ('share/' + NAME + '/data', glob('data/*.npz')),
])
