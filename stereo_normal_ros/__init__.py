# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Normal-stereo triangulation by solution (18), and principal-point correction.

Three subpackages, imports pointing inward only: :mod:`stereo_normal_ros.core`
(the mathematics; numpy and OpenCV, no ROS), :mod:`stereo_normal_ros.ros`
(message conversions, parameters, the nodes) and :mod:`stereo_normal_ros.tools`
(command line, demo, scene, bags, benchmarks).

The public names below are imported on first use, not with the package: the
nodes' executables import this package before anything else, and must be
able to take a Ctrl-C from their first instruction on (numpy and numba take
seconds to import on a busy machine).
"""

import importlib

# public name: the module that defines it
_EXPORTS = {
    'CorrectionResult': 'stereo_normal_ros.core.correction',
    'DriftEstimate': 'stereo_normal_ros.core.drift',
    'NormalRig': 'stereo_normal_ros.core.nview',
    'NormalStereoRig': 'stereo_normal_ros.core.geometry',
    'StereoTriangulation': 'stereo_normal_ros.core.geometry',
    'TrackTriangulation': 'stereo_normal_ros.core.nview',
    'correct_principal_points': 'stereo_normal_ros.core.correction',
    'estimate_drift': 'stereo_normal_ros.core.drift',
    'project': 'stereo_normal_ros.core.geometry',
    'solution18': 'stereo_normal_ros.core.geometry',
    'triangulate': 'stereo_normal_ros.core.geometry',
    'triangulate_photogrammetric': 'stereo_normal_ros.core.geometry',
    'triangulate_tracks': 'stereo_normal_ros.core.nview',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    """Import a public name from its module when it is first asked for (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list:
    """List the public names with the module's own."""
    return sorted(set(globals()) | set(_EXPORTS))
