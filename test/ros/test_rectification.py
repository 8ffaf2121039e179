# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Raw images rectified with their camera info: maps once per calibration, all three models."""

import cv2
import numpy as np
import pytest
from raw_camera import raw_camera_info, raw_image, rotation
from stereo_normal_ros.ros.rectification import rectification_maps, Rectifier

WIDTH, HEIGHT = 320, 240
P = [300.0, 0.0, 160.0, 0.0, 0.0, 300.0, 120.0, 0.0, 0.0, 0.0, 1.0, 0.0]
DISTORTIONS = {'plumb_bob': (-0.06, 0.02, 0.0008, -0.0005, 0.0),
               'rational_polynomial': (-0.05, 0.01, 0.0005, 0.0003, 0.0, 0.01, 0.0, 0.0),
               'equidistant': (0.02, -0.01, 0.0, 0.0)}


def _scene():
    rng = np.random.default_rng(5)
    noise = rng.normal(0.0, 1.0, (HEIGHT, WIDTH)).astype(np.float32)
    return cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 3.0), None, 0, 255,
                         cv2.NORM_MINMAX).astype(np.uint8)


@pytest.mark.parametrize('model', list(DISTORTIONS))
def test_a_raw_image_rectifies_back_to_the_rectified_one(model):
    scene = _scene()
    info = raw_camera_info(WIDTH, HEIGHT, P, DISTORTIONS[model], rotation(0.5, (1, 2, 0)),
                           model=model)
    raw = raw_image(scene, info)
    assert np.abs(raw.astype(int) - scene).mean() > 5      # the distortion is visible
    back = rectification_maps(info).remap(raw)
    inner = (slice(20, -20), slice(20, -20))
    assert np.abs(back[inner].astype(int) - scene[inner]).mean() < 1.5


def test_the_maps_are_built_once_per_calibration_and_rebuilt_when_it_changes():
    rectifier = Rectifier()
    assert rectifier.maps is None
    info = raw_camera_info(WIDTH, HEIGHT, P)
    assert rectifier.update(info) and not rectifier.update(info) and rectifier.builds == 1
    changed = raw_camera_info(WIDTH, HEIGHT, P, (-0.05, 0.0, 0.0, 0.0, 0.0))
    assert rectifier.update(changed) and rectifier.builds == 2
    assert rectifier.maps.map_x.shape == (HEIGHT, WIDTH)


@pytest.mark.parametrize('change, match', [
    ({'distortion_model': 'fov'}, 'cannot be rectified'),
    ({'d': [0.1, 0.2]}, 'needs 5'),
    ({'k': [0.0] * 9}, 'focal'),
])
def test_a_camera_info_that_cannot_rectify_is_refused(change, match):
    info = raw_camera_info(WIDTH, HEIGHT, P)
    for name, value in change.items():
        setattr(info, name, value)
    with pytest.raises(ValueError, match=match):
        Rectifier().update(info)


def test_a_repeated_camera_info_is_recognised_whatever_object_carries_it():
    # Each frame brings its camera info: a new message with the same values
    # is the same calibration, a change of any field is seen.
    rectifier = Rectifier()
    assert rectifier.update(raw_camera_info(WIDTH, HEIGHT, P))
    maps = rectifier.maps
    for _ in range(3):
        assert not rectifier.update(raw_camera_info(WIDTH, HEIGHT, P))
    assert rectifier.maps is maps and rectifier.builds == 1
    changes = {'k': lambda info: info.k.__setitem__(0, 301.0),
               'd': lambda info: info.d.__setitem__(1, 0.03),
               'r': lambda info: setattr(info, 'r', list(rotation(0.2, (0, 1, 0)).ravel())),
               'p': lambda info: info.p.__setitem__(2, 161.0),
               'width': lambda info: setattr(info, 'width', WIDTH + 2),
               'model': lambda info: setattr(info, 'distortion_model', 'rational_polynomial')
               or setattr(info, 'd', [0.0] * 8)}
    for name, change in changes.items():
        rectifier.update(raw_camera_info(WIDTH, HEIGHT, P))     # back to the first
        builds, maps = rectifier.builds, rectifier.maps
        info = raw_camera_info(WIDTH, HEIGHT, P)
        change(info)
        assert rectifier.update(info), name
        assert rectifier.builds == builds + 1 and rectifier.maps is not maps
        assert not rectifier.update(info)
    # Plain sequences (not arrays) are read the same way.
    info = raw_camera_info(WIDTH, HEIGHT, P)

    class Plain:
        pass

    plain = Plain()
    for name in ('width', 'height', 'distortion_model'):
        setattr(plain, name, getattr(info, name))
    for name in ('k', 'd', 'r', 'p'):
        setattr(plain, name, [float(x) for x in getattr(info, name)])
    assert rectifier.update(plain) and not rectifier.update(plain)
    assert not rectifier.update(info)          # the same values as plain


def test_an_equivalent_camera_info_does_not_rebuild_and_a_bad_one_is_refused_after_a_good():
    rectifier = Rectifier()
    zeros = raw_camera_info(WIDTH, HEIGHT, P, (0.0,) * 5)
    assert rectifier.update(zeros)
    # No D at all means no distortion: the same calibration, other fields.
    empty = raw_camera_info(WIDTH, HEIGHT, P, ())
    assert not rectifier.update(empty) and not rectifier.update(empty)
    assert rectifier.builds == 1
    bad = raw_camera_info(WIDTH, HEIGHT, P, (0.0,) * 5)
    bad.k = [0.0] * 9
    for _ in range(2):
        with pytest.raises(ValueError, match='focal'):
            rectifier.update(bad)
    assert not rectifier.update(zeros) and rectifier.builds == 1
