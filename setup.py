# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Build script of the stereo_normal_ros ament_python package."""

from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'stereo_normal_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', package_name, 'config'),
         glob('config/*.yaml') + glob('config/*.xml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='stereo_normal_ros maintainers',
    maintainer_email='maintainers@stereo-normal-ros.org',
    description='Normal-stereo triangulation (solution (18)) and principal-point correction.',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            'triangulation_node = stereo_normal_ros.ros.executables:triangulation_node',
            'stereo_matcher_node = stereo_normal_ros.ros.executables:stereo_matcher_node',
            'stereo_pipeline_node = stereo_normal_ros.ros.executables:stereo_pipeline_node',
        ],
    },
)
