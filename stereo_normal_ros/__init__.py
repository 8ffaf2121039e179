# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Normal-stereo triangulation by solution (18), and principal-point correction.

The geometry core (:mod:`stereo_normal_ros.geometry`) and the correction
(:mod:`stereo_normal_ros.correction`) need numpy and OpenCV only; the ROS
node lives in :mod:`stereo_normal_ros.node`.
"""

from stereo_normal_ros.correction import correct_principal_points, CorrectionResult
from stereo_normal_ros.geometry import (
    NormalStereoRig, project, solution18, StereoTriangulation, triangulate,
    triangulate_photogrammetric)

__all__ = [
    'CorrectionResult',
    'NormalStereoRig',
    'StereoTriangulation',
    'correct_principal_points',
    'project',
    'solution18',
    'triangulate',
    'triangulate_photogrammetric',
]
