# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The camera model: sensor_msgs/CameraInfo as a validated, frozen `CameraModel`.

`camera_model_from_info` checks a CameraInfo once (sizes, finiteness, focal
lengths, the rows of K and P, R a rotation, the distortion model and its
coefficients, square rectified pixels, no binning or region of interest);
`rectify_points` maps raw pixels into the rectified image through OpenCV, and
`rectified_intrinsics` gives the focal length and principal point the
geometry core needs. It imports OpenCV and the message types, never rclpy.
"""

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import CameraInfo

__all__ = [
    'CameraModel',
    'camera_model_from_info',
    'rectified_intrinsics',
    'rectify_points',
]

# Distortion models rectify_points understands, with the lengths of D each
# accepts besides 0 (no distortion). plumb_bob and rational_polynomial are
# the same OpenCV model family, which takes 4, 5, 8, 12 or 14 coefficients.
_DISTORTION_LENGTHS = {
    'plumb_bob': (4, 5, 8, 12, 14),
    'rational_polynomial': (4, 5, 8, 12, 14),
    'equidistant': (4,),
}
# OpenCV's default undistortPoints stops after 5 iterations, which leaves
# errors of a quarter pixel at the corners of a wide-angle lens. Iterate to a
# reprojection error below 1e-10 px instead (at most 100 iterations).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
_ROTATION_TOLERANCE = 1e-6
_HOMOGENEOUS_ROW_TOLERANCE = 1e-9


def _frozen(values, shape, name):
    matrix = np.array(values, dtype=np.float64)
    if matrix.shape != shape:
        raise ValueError(f'{name} must have shape {shape}, got {matrix.shape}')
    bad = np.argwhere(~np.isfinite(matrix))
    if bad.size:
        index = ', '.join(str(i) for i in bad[0])
        raise ValueError(f'{name}[{index}] is {matrix[tuple(bad[0])]}; '
                         f'every entry of {name} must be finite')
    matrix.flags.writeable = False
    return matrix


def _check_focal(matrix, name):
    for axis, label in ((0, 'fx'), (1, 'fy')):
        value = matrix[axis, axis]
        if not value > 0.0:
            raise ValueError(f'{name}[{axis}, {axis}] ({label}) is {value}; focal lengths '
                             f'must be positive (an all-zero {name} means uncalibrated)')


@dataclass(frozen=True, eq=False)
class CameraModel:
    """
    A calibrated camera, as described by sensor_msgs/CameraInfo.

    Built by `camera_model_from_info`; validated on construction.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    distortion_model : str
        'plumb_bob', 'rational_polynomial', 'equidistant', or any other name
        when `D` is empty or zero (no distortion).
    K : numpy.ndarray, shape (3, 3)
        Intrinsic matrix of the raw (distorted) image, pixels.
    D : numpy.ndarray, shape (k,)
        Distortion coefficients of `distortion_model` (k may be 0).
    R : numpy.ndarray, shape (3, 3)
        Rectification rotation, a proper rotation matrix.
    P : numpy.ndarray, shape (3, 4)
        Projection matrix of the rectified image, pixels; ``P[0, 3]`` is
        ``-fx * B`` for the right camera of a horizontal pair.

    All arrays are read-only float64 copies.

    """

    width: int
    height: int
    distortion_model: str
    K: np.ndarray
    D: np.ndarray
    R: np.ndarray
    P: np.ndarray

    def __post_init__(self) -> None:
        """Validate and freeze the matrices; raise ValueError naming the problem."""
        set_field = object.__setattr__
        set_field(self, 'width', int(self.width))
        set_field(self, 'height', int(self.height))
        set_field(self, 'distortion_model', str(self.distortion_model))
        set_field(self, 'K', _frozen(self.K, (3, 3), 'K'))
        set_field(self, 'R', _frozen(self.R, (3, 3), 'R'))
        set_field(self, 'P', _frozen(self.P, (3, 4), 'P'))
        d = np.array(self.D, dtype=np.float64).reshape(-1)
        set_field(self, 'D', _frozen(d, d.shape, 'D'))
        if self.width < 0 or self.height < 0:
            raise ValueError(f'image size {self.width}x{self.height} must not be negative')
        _check_focal(self.K, 'K')
        _check_focal(self.P, 'P')
        if np.abs(self.K[2] - (0.0, 0.0, 1.0)).max() > _HOMOGENEOUS_ROW_TOLERANCE:
            raise ValueError(f'K[2, :] must be [0, 0, 1], got {self.K[2].tolist()}')
        if np.abs(self.P[2] - (0.0, 0.0, 1.0, 0.0)).max() > _HOMOGENEOUS_ROW_TOLERANCE:
            raise ValueError(f'P[2, :] must be [0, 0, 1, 0], got {self.P[2].tolist()}')
        skew_limit = _HOMOGENEOUS_ROW_TOLERANCE * self.P[0, 0]
        if abs(self.P[0, 1]) > skew_limit or abs(self.P[1, 0]) > skew_limit:
            raise ValueError(f'P must have no skew: P[0, 1] = {self.P[0, 1]}, '
                             f'P[1, 0] = {self.P[1, 0]} (expected 0)')
        with np.errstate(over='ignore', invalid='ignore'):     # huge entries: inf, refused below
            orthogonality = np.abs(self.R @ self.R.T - np.eye(3)).max()
        if orthogonality > _ROTATION_TOLERANCE or np.linalg.det(self.R) < 0.0:
            raise ValueError(f'R must be a rotation matrix: |R R^T - I| = {orthogonality:.3g}, '
                             f'det R = {np.linalg.det(self.R):.6g}')
        lengths = _DISTORTION_LENGTHS.get(self.distortion_model)
        if lengths is None:
            if np.any(self.D != 0.0):
                raise ValueError(
                    f'distortion model {self.distortion_model!r} is not supported with '
                    f'nonzero D {self.D.tolist()}; supported: '
                    f'{", ".join(sorted(_DISTORTION_LENGTHS))}')
        elif self.D.size not in (0,) + lengths:
            raise ValueError(
                f'distortion model {self.distortion_model!r} takes '
                f'{" or ".join(str(n) for n in lengths)} coefficients, D has {self.D.size}')

    def __eq__(self, other: object) -> bool:
        """Return whether both describe the same camera (all fields equal)."""
        if not isinstance(other, CameraModel):
            return NotImplemented
        return (self.width == other.width and self.height == other.height
                and self.distortion_model == other.distortion_model
                and all(np.array_equal(a, b) for a, b in zip(
                    (self.K, self.D, self.R, self.P), (other.K, other.D, other.R, other.P))))

    def __hash__(self) -> int:
        """Hash consistent with `__eq__`."""
        return hash((self.width, self.height, self.distortion_model, self.K.tobytes(),
                     self.D.tobytes(), self.R.tobytes(), self.P.tobytes()))

    @property
    def focal_length_px(self) -> float:
        """Focal length fx of the rectified image, ``P[0, 0]``, pixels."""
        return float(self.P[0, 0])

    @property
    def focal_length_y_px(self) -> float:
        """Focal length fy of the rectified image, ``P[1, 1]``, pixels."""
        return float(self.P[1, 1])

    @property
    def principal_point_px(self) -> np.ndarray:
        """Principal point (cx, cy) of the rectified image from P, shape (2,), pixels."""
        return np.array([self.P[0, 2], self.P[1, 2]])

    @property
    def raw_focal_length_px(self) -> float:
        """Focal length fx of the raw image, ``K[0, 0]``, pixels."""
        return float(self.K[0, 0])

    @property
    def raw_principal_point_px(self) -> np.ndarray:
        """Principal point (cx, cy) of the raw image from K, shape (2,), pixels."""
        return np.array([self.K[0, 2], self.K[1, 2]])

    @property
    def baseline_m(self) -> float:
        """
        Stereo baseline term Tx = -P[0, 3] / P[0, 0], metres.

        The base length B for the right camera of a horizontal pair, 0 for
        the left (or a monocular) camera.
        """
        return float(-self.P[0, 3] / self.P[0, 0])

    @property
    def baseline_y_m(self) -> float:
        """Stereo baseline term Ty = -P[1, 3] / P[1, 1], metres (vertical pairs)."""
        return float(-self.P[1, 3] / self.P[1, 1])

    @property
    def pixel_aspect_error(self) -> float:
        """Relative mismatch ``|fy / fx - 1|`` of the rectified image (P)."""
        return float(abs(self.P[1, 1] / self.P[0, 0] - 1.0))


def camera_model_from_info(msg: CameraInfo,
                           max_pixel_aspect_error: float = 1e-3) -> CameraModel:
    """
    Build a validated `CameraModel` from a sensor_msgs/CameraInfo.

    An all-zero ``r`` (left unset by some drivers) is read as the identity.
    Non-square rectified pixels (P's fx != fy) break the normal-stereo
    formula, which uses one focal length for both image axes: they are
    rejected beyond `max_pixel_aspect_error`. K may have non-square pixels;
    rectification through P removes them.

    Parameters
    ----------
    msg : sensor_msgs.msg.CameraInfo
        Camera info; binning and region of interest must be trivial.
    max_pixel_aspect_error : float
        Largest accepted ``|P[1, 1] / P[0, 0] - 1|``; ``math.inf`` accepts
        any.

    Returns
    -------
    CameraModel
        The camera.

    Raises
    ------
    ValueError
        Naming the problem: wrong number of entries in k, r or p; a
        non-finite entry; a zero or negative focal length (an uncalibrated
        camera publishes zeros); a bad last row of K or P; skew in P; R not
        a rotation; an unsupported distortion model with nonzero D or a D of
        the wrong length; non-square rectified pixels; binning or a region
        of interest (not supported).

    """
    for name, size in (('k', 9), ('r', 9), ('p', 12)):
        found = np.size(getattr(msg, name))
        if found != size:
            raise ValueError(f'CameraInfo.{name} has {found} entries; expected {size}')
    if max(msg.binning_x, 1) != 1 or max(msg.binning_y, 1) != 1:
        raise ValueError(f'CameraInfo binning {msg.binning_x}x{msg.binning_y} is not '
                         f'supported (keypoints must be in full-resolution pixels)')
    roi = msg.roi
    full_roi = (roi.width in (0, msg.width) and roi.height in (0, msg.height))
    if roi.x_offset or roi.y_offset or not full_roi:
        raise ValueError(f'CameraInfo region of interest (x {roi.x_offset}, y {roi.y_offset}, '
                         f'{roi.width}x{roi.height}) is not supported (keypoints must be '
                         f'in full-image pixels)')
    rotation = np.asarray(msg.r, dtype=np.float64).reshape(3, 3)
    if not np.any(rotation):
        rotation = np.eye(3)
    model = CameraModel(
        width=msg.width, height=msg.height, distortion_model=msg.distortion_model,
        K=np.asarray(msg.k, dtype=np.float64).reshape(3, 3),
        D=np.asarray(msg.d, dtype=np.float64),
        R=rotation,
        P=np.asarray(msg.p, dtype=np.float64).reshape(3, 4))
    aspect = model.pixel_aspect_error
    if not aspect <= max_pixel_aspect_error:
        raise ValueError(
            f'rectified pixels are not square: P[0, 0] (fx) = {model.P[0, 0]}, '
            f'P[1, 1] (fy) = {model.P[1, 1]}, |fy / fx - 1| = {aspect:.3g} > '
            f'{max_pixel_aspect_error:g}; the normal-stereo formula needs fx == fy')
    return model


def rectified_intrinsics(model: CameraModel) -> tuple[float, np.ndarray]:
    """
    Return the rectified-image intrinsics the geometry core needs.

    Parameters
    ----------
    model : CameraModel
        The camera.

    Returns
    -------
    focal_length_px : float
        ``P[0, 0]``, pixels (the core's ``d``).
    principal_point_px : numpy.ndarray, shape (2,)
        ``(P[0, 2], P[1, 2])``, pixels.

    """
    return model.focal_length_px, model.principal_point_px


def rectify_points(uv: npt.ArrayLike, model: CameraModel) -> np.ndarray:
    """
    Map raw (distorted) pixel coordinates into the rectified image.

    Undistorts with K and D, rotates by R and projects with P: the inverse of
    ``cv2.projectPoints`` followed by rectification. Uses
    ``cv2.undistortPointsIter`` (iterated to a reprojection error below
    1e-10 px, not OpenCV's default 5 iterations) for 'plumb_bob',
    'rational_polynomial' and distortion-free models, and
    ``cv2.fisheye.undistortPoints`` for 'equidistant'.

    Parameters
    ----------
    uv : array_like, shape (N, 2)
        Raw image coordinates (u, v), pixels.
    model : CameraModel
        The camera.

    Returns
    -------
    numpy.ndarray, shape (N, 2), float64
        Rectified image coordinates (u, v), pixels (P's frame). Non-finite
        input gives NaN.

    Raises
    ------
    ValueError
        If `uv` does not have shape (N, 2).

    """
    with np.errstate(invalid='ignore'):        # a value float64 cannot hold becomes NaN
        points = np.asarray(uv, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 2:
        raise ValueError(f'uv must have shape (N, 2), got {points.shape}')
    if points.shape[0] == 0:
        return np.empty((0, 2))
    src = np.ascontiguousarray(points).reshape(-1, 1, 2)
    if model.distortion_model == 'equidistant':
        distortion = model.D if model.D.size else np.zeros(4)
        out = cv2.fisheye.undistortPoints(
            src, model.K, distortion, R=model.R, P=model.P, criteria=_UNDISTORT_CRITERIA)
    else:
        distortion = model.D if model.D.size and np.any(model.D) else np.zeros(5)
        out = cv2.undistortPointsIter(
            src, model.K, distortion, model.R, model.P, _UNDISTORT_CRITERIA)
    return out.reshape(-1, 2).astype(np.float64, copy=False)
