# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Tests of the synthetic rover scene: geometry, noise, wrong matches, messages."""

import pathlib

import numpy as np
import pytest
from std_msgs.msg import Header
from stereo_normal_ros.core.geometry import NormalStereoRig
from stereo_normal_ros.core.geometry import project
from stereo_normal_ros.core.geometry import triangulate
from stereo_normal_ros.ros.camera_model import camera_model_from_info
from stereo_normal_ros.ros.pointcloud import KEYPOINT_PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import read_keypoint_pairs
from stereo_normal_ros.ros.pointcloud import read_reference_observations
from stereo_normal_ros.tools.scene import load_node_parameters
from stereo_normal_ros.tools.scene import RoverScene
from stereo_normal_ros.tools.scene import simulate_frame
from stereo_normal_ros.tools.scene import simulate_reference_marks
from stereo_normal_ros.tools.scene_messages import camera_info_message
from stereo_normal_ros.tools.scene_messages import keypoint_pairs_message
from stereo_normal_ros.tools.scene_messages import reference_observation_fields
from stereo_normal_ros.tools.scene_messages import reference_observations_message

CONFIG = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'stereo_normal.yaml'


@pytest.fixture
def scene():
    return RoverScene.from_config_file(CONFIG, np.random.default_rng(0))


def _header(sec=5, nanosec=250):
    header = Header(frame_id='somewhere')
    header.stamp.sec = sec
    header.stamp.nanosec = nanosec
    return header


def _relative(scene, frame):
    left, right = scene.triangulation_pair
    return (frame.uv_left_px - scene.camera(left).principal_point_px,
            frame.uv_right_px - scene.camera(right).principal_point_px)


def test_scene_reads_the_default_rig(scene):
    assert scene.camera_names == ('left', 'right', 'top')
    assert scene.triangulation_pair == ('left', 'right')
    assert scene.base_frame == 'base_link'
    np.testing.assert_allclose(scene.camera('top').position_m, [0.30, 0.0, 0.92])
    np.testing.assert_allclose(scene.optical_axis, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(scene.image_y_axis, [0.0, 0.0, -1.0])    # j = ζ0 × i
    assert scene.pair_rig.baseline == pytest.approx(0.12)
    assert scene.pair_rig.focal_length == 700.0


def test_noise_free_pairs_triangulate_back_to_the_truth(scene):
    frame = simulate_frame(scene, np.random.default_rng(1), 500, noise_px=0.0,
                           wrong_match_fraction=0.0)
    result = triangulate(scene.pair_rig, *_relative(scene, frame))
    assert result.valid.all()
    np.testing.assert_allclose(result.points, frame.points_base_m, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(result.epipolar_error, 0.0, atol=1e-9)


def test_projection_matches_the_geometry_core_for_every_camera(scene):
    points = simulate_frame(scene, np.random.default_rng(2), 50).points_base_m
    left = scene.camera('left')
    for name in ('right', 'top'):
        rig = NormalStereoRig.from_geometry(
            scene.camera(name).position_m, left.position_m, scene.optical_axis,
            scene.image_x_axis, 700.0)
        camera = scene.camera(name)
        expected = project(rig, points, camera=1) + camera.true_principal_point_px
        np.testing.assert_allclose(scene.project(points, name), expected, atol=1e-9)


def test_top_camera_principal_point_is_off_by_the_injected_offset(scene):
    marks = simulate_reference_marks(scene, np.random.default_rng(3), 30, noise_px=0.0)
    assert marks.uv_px.shape == (30, 3, 2)
    for index, name in enumerate(scene.camera_names):
        stated = scene.project(marks.points_base_m, name, true_principal_point=False)
        offset = marks.uv_px[:, index] - stated
        expected = (3.0, -2.0) if name == 'top' else (0.0, 0.0)
        np.testing.assert_allclose(offset, np.broadcast_to(expected, offset.shape), atol=1e-9)
        np.testing.assert_allclose(scene.camera(name).principal_point_px, (640.0, 360.0))


def test_reference_marks_are_ahead_and_seen_by_every_camera(scene):
    marks = simulate_reference_marks(scene, np.random.default_rng(4), 30)
    assert np.all((marks.points_base_m[:, 0] >= 3.0) & (marks.points_base_m[:, 0] <= 10.0))
    for index, name in enumerate(scene.camera_names):
        assert scene.in_image(marks.uv_px[:, index], name).all()


def test_terrain_is_in_front_within_bounds_and_visible_in_both_images(scene):
    frame = simulate_frame(scene, np.random.default_rng(5), 3000)
    points = frame.points_base_m
    assert points.shape == (3000, 3)
    assert points[:, 0].min() >= 2.0 and points[:, 0].max() <= 15.0
    assert np.abs(points[:, 1]).max() <= 4.0
    assert points[:, 2].min() >= 0.0 and points[:, 2].max() <= 1.0
    assert points[:, 2].max() > 0.1, 'no rocks'
    for name, uv in (('left', frame.uv_left_px), ('right', frame.uv_right_px)):
        assert scene.in_image(uv, name).all()


def test_pixel_noise_has_the_requested_spread(scene):
    frame = simulate_frame(scene, np.random.default_rng(6), 4000, wrong_match_fraction=0.0)
    residual = np.concatenate([
        frame.uv_left_px - scene.project(frame.points_base_m, 'left'),
        frame.uv_right_px - scene.project(frame.points_base_m, 'right')])
    assert residual.std() == pytest.approx(0.3, rel=0.05)
    assert abs(residual.mean()) < 0.02


def test_wrong_matches_are_there_and_mostly_detectable(scene):
    frame = simulate_frame(scene, np.random.default_rng(7), 2000)
    wrong = frame.wrong_match
    assert wrong.sum() == 60
    truth_right = scene.project(frame.points_base_m, 'right')
    shift = np.abs(frame.uv_right_px[:, 0] - truth_right[:, 0])
    assert shift[wrong].min() >= 2.5
    assert np.abs(frame.uv_right_px[wrong, 1] - frame.uv_left_px[wrong, 1]).max() <= 3.0
    result = triangulate(scene.pair_rig, *_relative(scene, frame))
    rejected = ~result.valid | (np.abs(result.epipolar_error) > scene.max_epipolar_error_px)
    assert rejected[wrong].mean() > 0.5
    assert rejected[~wrong].mean() < 0.05


def test_predicted_error_matches_the_noisy_triangulation(scene):
    frame = simulate_frame(scene, np.random.default_rng(8), 4000, wrong_match_fraction=0.0)
    result = triangulate(scene.pair_rig, *_relative(scene, frame))
    errors = np.linalg.norm(result.points - frame.points_base_m, axis=1)
    along, across = scene.predicted_error_m(frame.points_base_m, 0.3)
    draws = np.random.default_rng(9).standard_normal((10, along.size, 3))
    model = np.sqrt((along * draws[..., 0]) ** 2
                    + across ** 2 * (draws[..., 1] ** 2 + draws[..., 2] ** 2))
    assert np.median(errors) == pytest.approx(np.median(model), rel=0.1)
    assert np.median(errors) > 0.05     # a real noise level, not a trivial one


def test_the_same_seed_gives_the_same_frame():
    frames = [simulate_frame(RoverScene.from_config_file(CONFIG, np.random.default_rng(11)),
                             np.random.default_rng(12), 100) for _ in range(2)]
    np.testing.assert_array_equal(frames[0].uv_right_px, frames[1].uv_right_px)
    np.testing.assert_array_equal(frames[0].wrong_match, frames[1].wrong_match)


def test_camera_info_messages_describe_the_rectified_rig(scene):
    header = _header()
    for name in scene.camera_names:
        msg = camera_info_message(scene, name, header)
        assert (msg.width, msg.height) == (1280, 720)
        assert msg.header.stamp.sec == 5 and msg.header.stamp.nanosec == 250
        assert msg.header.frame_id == f'{name}_optical_frame'
        assert msg.distortion_model == 'plumb_bob'
        np.testing.assert_array_equal(msg.d, np.zeros(5))
        np.testing.assert_array_equal(np.reshape(msg.r, (3, 3)), np.eye(3))
        p = np.reshape(msg.p, (3, 4))
        np.testing.assert_array_equal(np.reshape(msg.k, (3, 3)), p[:, :3])
        assert (p[0, 0], p[1, 1], p[0, 2], p[1, 2]) == (700.0, 700.0, 640.0, 360.0)
        assert p[0, 3] == pytest.approx(-84.0 if name == 'right' else 0.0)
        model = camera_model_from_info(msg)
        assert model.baseline_m == pytest.approx(0.12 if name == 'right' else 0.0)


def test_keypoint_message_carries_the_frame_as_float32(scene):
    frame = simulate_frame(scene, np.random.default_rng(13), 300)
    msg = keypoint_pairs_message(frame, _header(), frame_id='left_optical_frame')
    assert [field.name for field in msg.fields] == list(KEYPOINT_PAIR_FIELDS)
    assert (msg.height, msg.width, msg.point_step, len(msg.data)) == (1, 300, 16, 4800)
    assert msg.header.frame_id == 'left_optical_frame' and msg.header.stamp.sec == 5
    uv_left, uv_right = read_keypoint_pairs(msg)
    assert uv_left.dtype == np.float32
    np.testing.assert_array_equal(uv_left, frame.uv_left_px.astype(np.float32))
    np.testing.assert_array_equal(uv_right, frame.uv_right_px.astype(np.float32))


def test_reference_observation_message_has_a_field_pair_per_camera(scene):
    marks = simulate_reference_marks(scene, np.random.default_rng(14), 30)
    msg = reference_observations_message(marks, _header())
    names = ['u_left', 'v_left', 'u_right', 'v_right', 'u_top', 'v_top']
    assert [field.name for field in msg.fields] == names
    assert list(reference_observation_fields(scene.camera_names)) == names
    assert (msg.width, msg.point_step) == (30, 24)
    observations = read_reference_observations(msg, scene.camera_names)
    np.testing.assert_allclose(observations, marks.uv_px, atol=1e-3)


def test_gauge_basis_is_orthonormal_and_holds_a_common_shift(scene):
    gauge = scene.gauge_basis()
    assert gauge.shape == (3, 6)
    np.testing.assert_allclose(gauge @ gauge.T, np.eye(3), atol=1e-12)
    shift = np.tile([0.7, -0.2], 3)
    np.testing.assert_allclose(gauge.T @ (gauge @ shift), shift, atol=1e-12)
    top_only = np.array([0.0, 0.0, 0.0, 0.0, 3.0, -2.0])
    assert np.linalg.norm(top_only - gauge.T @ (gauge @ top_only)) > 1.0


def test_bad_parameters_are_rejected(tmp_path):
    missing = tmp_path / 'other.yaml'
    missing.write_text('some_other_node:\n  ros__parameters: {a: 1}\n')
    with pytest.raises(ValueError, match='stereo_normal_triangulation: ros__parameters'):
        load_node_parameters(missing)
    parameters = load_node_parameters(CONFIG)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match='triangulation_pair'):
        RoverScene.from_parameters(dict(parameters, triangulation_pair=['left', 'left']), rng)
    tilted = dict(parameters, cameras=dict(parameters['cameras'],
                                           top={'position': [0.5, 0.0, 0.92]}))
    with pytest.raises(ValueError, match='not a normal stereo rig'):
        RoverScene.from_parameters(tilted, rng)
    with pytest.raises(ValueError, match='lack'):
        RoverScene.from_parameters({'camera_names': ['left']}, rng)


def test_tracks_keep_the_pair_pixels_and_add_the_other_cameras(scene):
    from stereo_normal_ros.core.nview import NormalRig, triangulate_tracks
    from stereo_normal_ros.tools.scene import simulate_tracks
    from stereo_normal_ros.tools.scene_messages import keypoint_tracks_message
    rng = np.random.default_rng(7)
    frame = simulate_frame(scene, rng, 400, noise_px=0.0, wrong_match_fraction=0.0)
    tracks = simulate_tracks(scene, rng, frame, noise_px=0.0)
    assert tracks.uv_px.shape == (400, 3, 2) and len(tracks) == 400
    np.testing.assert_array_equal(tracks.uv_px[:, 0], frame.uv_left_px)
    np.testing.assert_array_equal(tracks.uv_px[:, 1], frame.uv_right_px)
    seen = np.isfinite(tracks.uv_px[:, 2, 0])
    inside = scene.in_image(scene.project(frame.points_base_m, 'top'), 'top')
    np.testing.assert_array_equal(seen, inside)         # NaN exactly outside the image
    assert seen.mean() > 0.95
    # The top camera's pixels are made with its true principal point, (+3, -2) px off.
    rig = NormalRig.from_geometry([c.position_m for c in scene.cameras], scene.optical_axis,
                                  scene.image_x_axis, 700.0)
    stated = np.stack([c.principal_point_px for c in scene.cameras])
    true = stated + [[0.0, 0.0], [0.0, 0.0], [3.0, -2.0]]
    exact = triangulate_tracks(rig, tracks.uv_px, principal_points=true)
    np.testing.assert_allclose(exact.points, frame.points_base_m, rtol=1e-9)
    biased = triangulate_tracks(rig, tracks.uv_px, principal_points=stated)
    assert np.median(biased.residual[seen]) > 1.0
    msg = keypoint_tracks_message(tracks, _header())
    assert [f.name for f in msg.fields] == ['u_left', 'v_left', 'u_right', 'v_right',
                                            'u_top', 'v_top']
    np.testing.assert_allclose(read_reference_observations(msg, scene.camera_names),
                               tracks.uv_px, rtol=1e-6, equal_nan=True)
