# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The dense peers of the matcher, as stereo_image_proc runs them, and one judge for all.

stereo_image_proc (Jazzy) computes its disparity with OpenCV's StereoBM by
default (StereoSGBM on request) and turns it into points with
``reprojectImageTo3D``. Its disparity node's defaults: prefilter size 9,
prefilter cap 31, correlation window 15, min disparity 0, disparity range
64, texture threshold 10, uniqueness ratio 15, speckle size 100, speckle
range 4; for SGBM the same window, range, cap, uniqueness and speckle
settings with P1 = 200, P2 = 400, disp12MaxDiff 0 and the single-pass mode
(``full_dp`` false).

The judge compares a disparity (``u_left - u_right``) at a left point with
the Middlebury ground truth of :mod:`stereo_normal_ros.tools.real_pair` at
the nearest pixel (points mapped back to the truth's 741 x 500 grid for a
resized pair, the truth scaled with the width): correct within 1 px, and
the relative depth error of the correct ones.
"""

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ['DenseResult', 'Judgement', 'PEERS', 'dense_matcher', 'dense_result',
           'disparity_range', 'judge', 'q_matrix', 'run_dense']

#: The peers, named as in the benchmark's rows.
PEERS = ('StereoBM', 'StereoSGBM')
_CORRECT_PX = 1.0
_WINDOW = 15
_MISSING_Z = 10000.0      # reprojectImageTo3D's mark of a missing disparity


def disparity_range(max_truth_px: float) -> int:
    """Return the smallest multiple of 16 (at least 64, the node's default) covering a range."""
    return max(64, int(16 * np.ceil(max_truth_px / 16.0)))


def dense_matcher(name: str, disparities: int):
    """Return OpenCV's StereoBM or StereoSGBM with stereo_image_proc's defaults."""
    if name == 'StereoBM':
        matcher = cv2.StereoBM_create(numDisparities=disparities, blockSize=_WINDOW)
        matcher.setPreFilterSize(9)
        matcher.setPreFilterCap(31)
        matcher.setTextureThreshold(10)
    elif name == 'StereoSGBM':
        matcher = cv2.StereoSGBM_create(minDisparity=0, numDisparities=disparities,
                                        blockSize=_WINDOW, P1=200, P2=400, disp12MaxDiff=0,
                                        preFilterCap=31, mode=cv2.STEREO_SGBM_MODE_SGBM)
    else:
        raise ValueError(f'peer must be one of {PEERS}, got {name!r}')
    matcher.setMinDisparity(0)
    matcher.setUniquenessRatio(15)
    matcher.setSpeckleWindowSize(100)
    matcher.setSpeckleRange(4)
    return matcher


@dataclass(frozen=True, eq=False)
class DenseResult:
    """
    One dense frame: the valid pixels, their disparity and the point count.

    Attributes
    ----------
    uv : ndarray, shape (N, 2), float64
        Left pixels with a disparity, px.
    disparity_px : ndarray, shape (N,), float64
        Their disparity ``u_left - u_right``, px.
    points : int
        Finite points of ``reprojectImageTo3D`` (stereo_image_proc's count).

    """

    uv: np.ndarray
    disparity_px: np.ndarray
    points: int


def run_dense(matcher, gray_left: np.ndarray, gray_right: np.ndarray,
              q_matrix: np.ndarray) -> tuple:
    """
    Compute one frame as stereo_image_proc does: disparity, then points.

    Returns
    -------
    disparity16 : ndarray, shape (H, W), int16
        OpenCV's fixed-point disparity (16 per pixel).
    points : ndarray, shape (H, W, 3), float32
        ``reprojectImageTo3D`` with missing values marked.

    """
    disparity16 = matcher.compute(gray_left, gray_right)
    disparity = disparity16.astype(np.float32) / 16.0
    points = cv2.reprojectImageTo3D(disparity, q_matrix, handleMissingValues=True)
    return disparity16, points


def dense_result(disparity16: np.ndarray, points: np.ndarray) -> DenseResult:
    """Return the valid pixels of a dense frame (not timed: the judge's input)."""
    z = points[..., 2]
    valid = (disparity16 >= 0) & np.isfinite(z) & (z != _MISSING_Z)
    rows, columns = np.nonzero(valid)
    return DenseResult(uv=np.column_stack([columns, rows]).astype(np.float64),
                       disparity_px=disparity16[rows, columns] / 16.0,
                       points=int(np.count_nonzero(valid)))


@dataclass(frozen=True)
class Judgement:
    """Accuracy against the ground truth: share correct and their median depth error."""

    judged: int
    correct_percent: float
    median_depth_error_percent: float


def judge(pair, uv_left: np.ndarray, disparity_px: np.ndarray,
          size: tuple | None = None) -> Judgement:
    """
    Judge disparities at left points against the pair's ground truth.

    Parameters
    ----------
    pair : real_pair.StereoPair
        The pair with its ground truth (741 x 500).
    uv_left : ndarray, shape (N, 2)
        Left points in the image used, px.
    disparity_px : ndarray, shape (N,)
        Their disparity ``u_left - u_right`` in the image used, px.
    size : tuple of 2 int, optional
        (width, height) of the image used, when resized from the pair's.

    Returns
    -------
    Judgement

    """
    truth_map = pair.disparity_px
    height, width = truth_map.shape
    sx, sy = (1.0, 1.0) if size is None else (size[0] / width, size[1] / height)
    uv = np.asarray(uv_left, dtype=np.float64).reshape(-1, 2)
    column = np.clip(np.rint((uv[:, 0] + 0.5) / sx - 0.5).astype(np.int64), 0, width - 1)
    row = np.clip(np.rint((uv[:, 1] + 0.5) / sy - 0.5).astype(np.int64), 0, height - 1)
    truth = truth_map[row, column].astype(np.float64) * sx
    judged = np.isfinite(truth)
    disparity = np.asarray(disparity_px, dtype=np.float64).reshape(-1)[judged]
    truth = truth[judged]
    correct = np.abs(disparity - truth) <= _CORRECT_PX
    if not correct.any():
        return Judgement(int(judged.sum()), 0.0, float('nan'))
    calibration = pair.calibration
    depth = calibration.depth_m(disparity[correct] / sx)
    depth_truth = calibration.depth_m(truth[correct] / sx)
    return Judgement(judged=int(judged.sum()),
                     correct_percent=100.0 * float(np.mean(correct)),
                     median_depth_error_percent=100.0 * float(
                         np.median(np.abs(depth - depth_truth) / depth_truth)))


def q_matrix(focal_length_px: float, principal_point_px: tuple, baseline_m: float,
             doffs_px: float) -> np.ndarray:
    """Return reprojectImageTo3D's Q of a rectified pair: Z = B f / (d + doffs)."""
    cx, cy = principal_point_px
    return np.array([[1.0, 0.0, 0.0, -cx],
                     [0.0, 1.0, 0.0, -cy],
                     [0.0, 0.0, 0.0, focal_length_px],
                     [0.0, 0.0, 1.0 / baseline_m, doffs_px / baseline_m]])
