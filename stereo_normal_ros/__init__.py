# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Normal-stereo triangulation by solution (18), and principal-point correction.

The geometry core (:mod:`stereo_normal_ros.geometry`) needs numpy and OpenCV
only; the ROS node lives in :mod:`stereo_normal_ros.node`.
"""

from stereo_normal_ros.geometry import (
    NormalStereoRig, project, solution18, StereoTriangulation, triangulate,
    triangulate_photogrammetric)

__all__ = [
    'NormalStereoRig',
    'StereoTriangulation',
    'project',
    'solution18',
    'triangulate',
    'triangulate_photogrammetric',
]
