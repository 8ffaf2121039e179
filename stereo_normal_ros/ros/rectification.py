# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Raw camera images rectified with their camera info, as image_proc's rectify does.

No rclpy here. A camera's camera_info describes the raw image (K, D, R) and
the rectified projection P. :class:`Rectifier` builds the remapping of one
camera once per calibration (``cv2.initUndistortRectifyMap`` for
``plumb_bob`` and ``rational_polynomial``, ``cv2.fisheye.initUndistortRectifyMap``
for ``equidistant``; float maps, bilinear interpolation), rebuilds it when
the calibration changes, and remaps grey images with it: the result is in
rectified pixels, the P camera's, which is what the triangulation node
expects with ``keypoints_rectified: true``.
"""

import threading
from typing import Optional

import cv2
import numpy as np

__all__ = ['DISTORTION_MODELS', 'RectificationMaps', 'Rectifier', 'rectification_maps']

#: Supported distortion models: number of coefficients in D.
DISTORTION_MODELS = {'plumb_bob': 5, 'rational_polynomial': 8, 'equidistant': 4}


class RectificationMaps:
    """
    One calibration's remapping: ``map_x``, ``map_y`` (float32, shape (H, W)).

    Attributes
    ----------
    width, height : int
        The raw (and rectified) image size.
    map_x, map_y : numpy.ndarray
        For each rectified pixel, where to sample the raw image.

    """

    __slots__ = ('width', 'height', 'map_x', 'map_y')

    def __init__(self, width: int, height: int, map_x: np.ndarray, map_y: np.ndarray) -> None:
        self.width = width
        self.height = height
        self.map_x = map_x
        self.map_y = map_y

    def remap(self, image: np.ndarray) -> np.ndarray:
        """Return ``image`` (raw, (H, W)) rectified (bilinear, black outside the raw image)."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)


def _calibration(info):
    """Return the hashable calibration of a CameraInfo, validated."""
    model = info.distortion_model
    if model not in DISTORTION_MODELS:
        raise ValueError(f'distortion model {model!r} cannot be rectified (supported: '
                         f'{", ".join(DISTORTION_MODELS)})')
    d = tuple(float(x) for x in info.d)
    need = DISTORTION_MODELS[model]
    if not d:
        d = (0.0,) * need
    if len(d) != need:
        raise ValueError(f'{model} needs {need} distortion coefficients, D has {len(d)}')
    k = tuple(float(x) for x in info.k)
    r = tuple(float(x) for x in info.r)
    p = tuple(float(x) for x in info.p)
    width, height = int(info.width), int(info.height)
    if width <= 0 or height <= 0:
        raise ValueError(f'camera info size {width}x{height} cannot be rectified')
    if len(k) != 9 or len(r) != 9 or len(p) != 12:
        raise ValueError('K, R and P must have 9, 9 and 12 entries')
    if not np.all(np.isfinite(k + r + p + d)) or k[0] <= 0 or k[4] <= 0 or p[0] <= 0:
        raise ValueError('K and P need positive finite focal lengths (uncalibrated camera?)')
    if not any(r):
        r = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    return model, width, height, k, d, r, p


def _fields(info):
    """
    Return a camera info's fields as they came, cheap to compare.

    Per frame, an unchanged calibration is recognised by these alone: the
    arrays' bytes (with their element format) rather than one Python float
    per entry, which costs the frame's remap several per cent.
    """
    fields = [info.distortion_model, info.width, info.height]
    for values in (info.k, info.d, info.r, info.p):
        try:
            view = memoryview(values)
        except TypeError:               # a list or tuple
            fields.append(tuple(values))
        else:
            fields.append((view.format, view.tobytes()))
    return tuple(fields)


def rectification_maps(info: object) -> RectificationMaps:
    """
    Build the rectification of a camera from its camera info.

    Parameters
    ----------
    info : sensor_msgs.msg.CameraInfo
        ``width``, ``height``, ``distortion_model`` (one of
        :data:`DISTORTION_MODELS`), ``k``, ``d``, ``r`` (all zero: identity), ``p``.

    Returns
    -------
    RectificationMaps

    Raises
    ------
    ValueError
        On an unsupported distortion model, a D of the wrong length, or an
        uncalibrated (zero) K or P.

    """
    model, width, height, k, d, r, p = _calibration(info)
    camera = np.array(k).reshape(3, 3)
    rotation = np.array(r).reshape(3, 3)
    projection = np.array(p).reshape(3, 4)[:, :3]
    size = (width, height)
    if model == 'equidistant':
        map_x, map_y = cv2.fisheye.initUndistortRectifyMap(
            camera, np.array(d).reshape(4, 1), rotation, projection, size, cv2.CV_32FC1)
    else:
        map_x, map_y = cv2.initUndistortRectifyMap(
            camera, np.array(d), rotation, projection, size, cv2.CV_32FC1)
    return RectificationMaps(width, height, map_x, map_y)


class Rectifier:
    """
    One camera's rectification, rebuilt when its calibration changes.

    :meth:`update` takes every camera info (cheap when nothing changed);
    :attr:`maps` is None until the first valid one. Thread-safe: the maps
    are replaced whole.

    Attributes
    ----------
    maps : RectificationMaps or None
        The current calibration's maps.
    builds : int
        How many times the maps were built.

    """

    def __init__(self) -> None:
        self.maps: Optional[RectificationMaps] = None
        self.builds = 0
        self._key = None
        self._fields = None
        self._lock = threading.Lock()

    def update(self, info: object) -> bool:
        """Take a camera info; return whether the maps were (re)built (ValueError if bad)."""
        fields = _fields(info)
        with self._lock:
            # The fields of the last valid camera info, unchanged: same calibration.
            if fields == self._fields:
                return False
        key = _calibration(info)
        with self._lock:
            if key != self._key:
                self.maps = rectification_maps(info)
                self._key = key
                self.builds += 1
                built = True
            else:
                built = False
            self._fields = fields
        return built
