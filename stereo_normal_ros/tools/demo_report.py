# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the demo reads off the node and how it states it.

The node's clouds read into float64 columns, the statistics the demo prints
(NaN when there is nothing to measure), a pixel offset as text, and
:class:`DemoError`, the demo's expected failure. Shared by the demo's
session (:mod:`stereo_normal_ros.tools.demo_session`) and its tracks
(:mod:`stereo_normal_ros.tools.demo_tracks`).
"""

import math
from typing import Sequence, TYPE_CHECKING, Union

import numpy as np

if TYPE_CHECKING:
    from sensor_msgs.msg import PointCloud2

__all__ = ['DemoError', 'POINT_FIELDS', 'Values', 'median', 'pair_text', 'percentile',
           'read_points']

#: The fields of the node's ``points`` cloud the demo reads.
POINT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')

#: Numbers the figures are made of: an array or a sequence of floats.
Values = Union[np.ndarray, Sequence[float]]


class DemoError(Exception):
    """An expected failure of the demo (the node did not come up, a call failed)."""


def read_points(msg: 'PointCloud2', names: Sequence[str] = POINT_FIELDS) -> np.ndarray:
    """
    Return the float64 columns ``names`` of a cloud of the node.

    Parameters
    ----------
    msg : sensor_msgs.msg.PointCloud2
        A ``points`` or ``track_points`` cloud.
    names : sequence of str, optional
        The fields to read (default: x, y, z, disparity, epipolar_error).

    Returns
    -------
    numpy.ndarray, shape (N, len(names))

    Raises
    ------
    DemoError
        If the cloud lacks a field or is malformed.

    """
    from stereo_normal_ros.ros.pointcloud import CloudFormatError, read_float_fields
    try:
        return read_float_fields(msg, names)
    except CloudFormatError as exc:
        raise DemoError(f'cannot read the points: {exc}') from None


def median(values: Values) -> float:
    """Return the median of `values`, NaN if there are none."""
    return float(np.median(values)) if np.size(values) else math.nan


def percentile(values: Values, q: float) -> float:
    """Return the `q`-th percentile of `values`, NaN if there are none."""
    return float(np.percentile(values, q)) if np.size(values) else math.nan


def pair_text(pair: Values) -> str:
    """Return a pixel pair (du, dv) as text, ``(+0.00, -0.00) px``."""
    return f'({pair[0]:+.2f}, {pair[1]:+.2f}) px'
