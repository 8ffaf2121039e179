# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the camera model built from real sensor_msgs/CameraInfo messages."""

import dataclasses
import subprocess
import sys

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.camera_model import CameraModel
from stereo_normal_ros.ros.camera_model import rectified_intrinsics
from stereo_normal_ros.ros.camera_model import rectify_points


FX, CX, CY, BASELINE_M = 800.0, 640.5, 360.25, 0.12


def _camera_info(tx=0.0, distortion_model='plumb_bob', d=(0.0,) * 5):
    # check_fields=False: a Python-built message can then carry wrong sizes
    # whatever ROS_PYTHON_CHECK_FIELDS says (the node must cope with those).
    msg = CameraInfo(check_fields=False, width=1280, height=720,
                     distortion_model=distortion_model)
    msg.header = Header(frame_id='cam')
    msg.d = [float(value) for value in d]
    msg.k = np.array([801.5, 0.0, 642.0, 0.0, 801.0, 359.0, 0.0, 0.0, 1.0])
    msg.r = np.eye(3).reshape(-1)
    msg.p = np.array([FX, 0.0, CX, tx, 0.0, FX, CY, 0.0, 0.0, 0.0, 1.0, 0.0])
    return msg


def test_camera_model_of_a_right_camera():
    model = camera_model_from_info(_camera_info(tx=-FX * BASELINE_M))
    assert (model.width, model.height, model.distortion_model) == (1280, 720, 'plumb_bob')
    assert model.focal_length_px == FX and model.focal_length_y_px == FX
    np.testing.assert_array_equal(model.principal_point_px, [CX, CY])
    assert model.raw_focal_length_px == 801.5
    np.testing.assert_array_equal(model.raw_principal_point_px, [642.0, 359.0])
    assert model.baseline_m == pytest.approx(BASELINE_M, rel=1e-15)
    assert model.baseline_y_m == 0.0
    assert model.K.shape == (3, 3) and model.R.shape == (3, 3) and model.P.shape == (3, 4)
    assert model.D.shape == (5,)
    focal, principal = rectified_intrinsics(model)
    assert focal == FX
    np.testing.assert_array_equal(principal, [CX, CY])
    assert camera_model_from_info(_camera_info()).baseline_m == 0.0   # a left camera


def test_camera_model_is_immutable_and_compares_by_value():
    info = _camera_info(tx=-96.0)
    model = camera_model_from_info(info)
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.width = 640
    with pytest.raises(ValueError, match='read-only'):
        model.P[0, 0] = 1.0
    info.p[0] = 999.0     # the model holds copies, not the message's arrays
    assert model.P[0, 0] == FX
    again = camera_model_from_info(_camera_info(tx=-96.0))
    assert again == model and hash(again) == hash(model)
    assert camera_model_from_info(_camera_info(tx=-95.0)) != model


def test_an_all_zero_r_means_no_rectification_rotation():
    info = _camera_info()
    info.r = np.zeros(9)
    np.testing.assert_array_equal(camera_model_from_info(info).R, np.eye(3))


def _with(**changes):
    def build():
        info = _camera_info()
        for name, (index, value) in changes.items():
            if index is None:
                setattr(info, name, value)
            else:
                getattr(info, name)[index] = value
        return info
    return build


CAMERA_ERRORS = [
    (_with(k=(0, 0.0)), r'K\[0, 0\] \(fx\) is 0.0; focal lengths must be positive'),
    (_with(k=(4, -801.0)), r'K\[1, 1\] \(fy\) is -801.0'),
    (_with(k=(None, np.zeros(9))), r'K\[0, 0\] \(fx\) is 0.0.*all-zero K means uncalibrated'),
    (_with(p=(0, 0.0)), r'P\[0, 0\] \(fx\) is 0.0'),
    (_with(p=(6, np.nan)), r'P\[1, 2\] is nan; every entry of P must be finite'),
    (_with(k=(2, np.inf)), r'K\[0, 2\] is inf'),
    (_with(d=(None, [0.1, np.nan, 0.0, 0.0, 0.0])), r'D\[1\] is nan'),
    (_with(k=(None, [800.0, 0.0, 640.0])), r'CameraInfo.k has 3 entries; expected 9'),
    (_with(p=(None, np.zeros(9))), r'CameraInfo.p has 9 entries; expected 12'),
    (_with(p=(10, 2.0)), r'P\[2, :\] must be \[0, 0, 1, 0\], got \[0.0, 0.0, 2.0, 0.0\]'),
    (_with(k=(7, 0.5)), r'K\[2, :\] must be \[0, 0, 1\]'),
    (_with(p=(1, 3.0)), r'P must have no skew: P\[0, 1\] = 3.0'),
    (_with(p=(5, 801.0)), r'rectified pixels are not square: .*\|fy / fx - 1\| = 0.00125 > 0.001'),
    (_with(r=(None, np.diag([1.0, 1.0, 2.0]).reshape(-1))), r'R must be a rotation matrix'),
    (_with(r=(None, np.diag([1.0, 1.0, -1.0]).reshape(-1))), r'det R = -1'),
    (_with(distortion_model=(None, 'kannala_brandt'), d=(None, [0.1, 0.0, 0.0, 0.0])),
     r"distortion model 'kannala_brandt' is not supported with nonzero D"),
    (_with(d=(None, [0.1, 0.0, 0.0])), r"'plumb_bob' takes 4 or 5 or 8 or 12 or 14 coefficients, "
                                       r'D has 3'),
    (_with(distortion_model=(None, 'equidistant')),
     r"'equidistant' takes 4 coefficients, D has 5"),
    (_with(binning_x=(None, 2)), r'binning 2x0 is not supported'),
    (_with(roi=(None, CameraInfo().roi.__class__(x_offset=10, width=100, height=100))),
     r'region of interest \(x 10, y 0, 100x100\) is not supported'),
]


@pytest.mark.parametrize('build, message', CAMERA_ERRORS)
def test_invalid_camera_info_is_rejected_with_the_reason(build, message):
    with pytest.raises(ValueError, match=message):
        camera_model_from_info(build())


def test_pixel_aspect_tolerance_is_adjustable():
    info = _with(p=(5, FX * (1 + 5e-4)))()
    assert camera_model_from_info(info).pixel_aspect_error == pytest.approx(5e-4)
    with pytest.raises(ValueError, match='not square'):
        camera_model_from_info(info, max_pixel_aspect_error=1e-4)


def test_unknown_model_without_distortion_and_full_roi_are_accepted():
    info = _camera_info(distortion_model='', d=())
    info.roi.width, info.roi.height = 1280, 720
    info.binning_x = info.binning_y = 1
    model = camera_model_from_info(info)
    assert model.D.shape == (0,)


# --------------------------------------------------------------------------
# rectify_points
# --------------------------------------------------------------------------

def _pixels(rng, count=400):
    return np.column_stack([rng.uniform(0.0, 1280.0, count), rng.uniform(0.0, 720.0, count)])


def test_rectify_points_without_distortion_or_rotation_is_the_identity():
    rng = np.random.default_rng(12)
    k = np.array([[FX, 0.0, CX], [0.0, FX, CY], [0.0, 0.0, 1.0]])
    model = CameraModel(1280, 720, 'plumb_bob', K=k, D=np.zeros(5), R=np.eye(3),
                        P=np.column_stack([k, np.zeros(3)]))
    uv = _pixels(rng)
    rectified = rectify_points(uv, model)
    assert rectified.shape == (400, 2) and rectified.dtype == np.float64
    np.testing.assert_allclose(rectified, uv, rtol=0.0, atol=1e-9)
    no_model = dataclasses.replace(model, distortion_model='', D=np.zeros(0))
    np.testing.assert_allclose(rectify_points(uv, no_model), uv, rtol=0.0, atol=1e-9)


def _scene(rng, count=500):
    """Points in front of the camera spanning a 1280x720 image (with margin)."""
    z = rng.uniform(2.0, 30.0, count)
    x = rng.uniform(-0.75, 0.75, count) * z
    y = rng.uniform(-0.42, 0.42, count) * z
    return np.column_stack([x, y, z])


@pytest.mark.parametrize('model_name, d', [
    ('plumb_bob', [-0.28, 0.09, 0.0012, -0.0007, -0.012]),
    ('rational_polynomial', [0.6, -0.05, 0.0008, 0.0011, -0.002, 0.95, 0.02, -0.01]),
])
def test_rectify_points_inverts_project_points(model_name, d):
    rng = np.random.default_rng(13)
    k = np.array([[802.0, 0.0, 641.0], [0.0, 799.0, 358.0], [0.0, 0.0, 1.0]])
    d = np.array(d)
    rotation = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    p = np.array([[FX, 0.0, CX, -FX * BASELINE_M], [0.0, FX, CY, 0.0], [0.0, 0.0, 1.0, 0.0]])
    model = CameraModel(1280, 720, model_name, K=k, D=d, R=rotation, P=p)
    scene = _scene(rng)
    raw, _ = cv2.projectPoints(scene, np.zeros(3), np.zeros(3), k, d)
    # Rectified image: rotate the ray by R, project with P's left 3x3.
    rays = scene @ rotation.T
    expected = (rays[:, :2] / rays[:, 2:]) * FX + (CX, CY)
    np.testing.assert_allclose(rectify_points(raw.reshape(-1, 2), model), expected,
                               rtol=0.0, atol=1e-6)


def test_rectify_points_equidistant_inverts_fisheye_project_points():
    rng = np.random.default_rng(14)
    k = np.array([[600.0, 0.0, 640.0], [0.0, 600.0, 360.0], [0.0, 0.0, 1.0]])
    d = np.array([0.05, -0.01, 0.002, -0.0005])
    p = np.column_stack([k, np.zeros(3)])
    model = CameraModel(1280, 720, 'equidistant', K=k, D=d, R=np.eye(3), P=p)
    scene = _scene(rng)
    raw, _ = cv2.fisheye.projectPoints(scene.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d)
    expected = scene[:, :2] / scene[:, 2:] * 600.0 + (640.0, 360.0)
    np.testing.assert_allclose(rectify_points(raw.reshape(-1, 2), model), expected,
                               rtol=0.0, atol=1e-6)


def test_rectify_points_edge_cases():
    model = camera_model_from_info(_camera_info(d=(-0.2, 0.05, 0.0, 0.0, 0.0)))
    uv = np.array([[100.0, 200.0], [np.nan, 5.0], [640.0, np.inf]])
    rectified = rectify_points(uv, model)
    assert np.isfinite(rectified[0]).all()
    assert np.isnan(rectified[1:]).all()
    assert rectify_points(np.empty((0, 2)), model).shape == (0, 2)
    read_only = uv[:1].copy()
    read_only.flags.writeable = False
    np.testing.assert_array_equal(rectify_points(read_only, model), rectified[:1])
    with pytest.raises(ValueError, match=r'uv must have shape \(N, 2\), got \(3,\)'):
        rectify_points([1.0, 2.0, 3.0], model)


def test_module_imports_without_rclpy():
    code = ('import sys, stereo_normal_ros.ros.camera_model; '
            'sys.exit(sorted(m for m in sys.modules if m.startswith("rclpy")) != [])')
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0
