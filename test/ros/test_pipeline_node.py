# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The single-process pipeline (ros/pipeline_node.py) on the real pair, against two nodes.

One frame of the Middlebury Motorcycle pair through the matcher and the
triangulation node twice: as two nodes talking over ``keypoint_pairs``
(what two processes do: the pairs serialized, read back in place) and as
``stereo_pipeline_node`` builds them (the pairs in memory). The points must
be the same bytes.
"""

import signal
import subprocess
import sys

from pipeline_harness import Pipeline, rig_parameters
import pytest
from stereo_normal_ros.ros.matcher_node import PAIR_FIELDS
from stereo_normal_ros.ros.pointcloud import read_float_fields
from stereo_normal_ros.ros.triangulation_node import POINT_FIELDS
from stereo_normal_ros.tools.real_pair import load_motorcycle
from stereo_normal_ros.tools.ros_env import child_environment, default_config_file
from test_real_pair import _through_both_nodes
from waiting import NODE_ACTIVE_LINE, OutputLines, wait_until


@pytest.fixture(scope='module')
def pair():
    return load_motorcycle()


def _one_frame(pair, single_process):
    """Return (keypoint_pairs, points, triangulation counts) of one frame of the pair."""
    params = rig_parameters(pair.calibration.baseline_m, extra={'max_disparity_px': 80.0})
    pipeline = Pipeline(params, params, single_process=single_process)
    try:
        pairs_msg, points_msg = _through_both_nodes(pipeline, pair)
        counts = pipeline.triangulation.counts()
    finally:
        pipeline.close()
    return pairs_msg, points_msg, counts


def test_one_process_gives_the_points_of_two_bit_for_bit(pair):
    pairs_two, points_two, counts_two = _one_frame(pair, single_process=False)
    pairs_one, points_one, counts_one = _one_frame(pair, single_process=True)
    # keypoint_pairs is still published, the same cloud.
    assert [f.name for f in pairs_one.fields] == list(PAIR_FIELDS)
    assert pairs_one.width == pairs_two.width > 300
    assert bytes(pairs_one.data) == bytes(pairs_two.data)
    # The points: the same message, byte for byte.
    assert points_one.header == points_two.header
    assert points_one.header.stamp == pairs_two.header.stamp
    assert points_one.fields == points_two.fields
    assert [f.name for f in points_one.fields] == list(POINT_FIELDS)
    assert (points_one.width, points_one.height, points_one.point_step, points_one.row_step,
            points_one.is_dense) == (points_two.width, points_two.height, points_two.point_step,
                                     points_two.row_step, points_two.is_dense)
    assert bytes(points_one.data) == bytes(points_two.data)
    assert points_one.width > 300
    assert read_float_fields(points_one, POINT_FIELDS).shape == (points_one.width, 5)
    # In one process the triangulation node got the cloud once, not over the topic too.
    for counts in (counts_one, counts_two):
        assert counts['messages_received'] == 1 and counts['messages_published'] == 1


def test_the_single_process_executable_runs_both_nodes_and_exits_0_on_sigint(tmp_path):
    import rclpy

    code = ('import sys; from stereo_normal_ros.ros.executables import stereo_pipeline_node; '
            'sys.exit(stereo_pipeline_node())')
    process = subprocess.Popen(
        [sys.executable, '-c', code, '--ros-args', '--params-file',
         str(default_config_file())],
        env=child_environment(), cwd=tmp_path, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)
    output = OutputLines(process)
    try:
        output.wait_for_line(NODE_ACTIVE_LINE)
    except AssertionError:
        process.kill()
        raise
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('pipeline_graph_probe', context=context)
    try:
        def both_nodes():
            return {'stereo_keypoint_matcher', 'stereo_normal_triangulation'} <= set(
                node.get_node_names())
        wait_until(both_nodes, 'both nodes in the graph', process=process)
        topics = {}

        def advertised():
            topics.update(node.get_topic_names_and_types())
            return '/points' in topics and '/keypoint_pairs' in topics
        wait_until(advertised, 'the topics /points and /keypoint_pairs', process=process)
        # The pairs do not go over the topic to the triangulation node.
        readers = {info.node_name for info in
                   node.get_subscriptions_info_by_topic('/keypoint_pairs')}
        assert 'stereo_normal_triangulation' not in readers
        output.wait_for_line('single process: keypoint_pairs pass')
        output.wait_for_line('triangulation kernel: ', 'using the numpy kernel')
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        output = output.finish()
    assert process.returncode == 0, output
    assert 'Traceback' not in output
    # Both nodes shut down cleanly, each logging its counters.
    assert output.count('shutting down; counts') == 2, output
