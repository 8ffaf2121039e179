# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The shipped parameter file: the rig once under ``/**``, each node's own keys under its name."""

import json
import os
import pathlib
import subprocess
import sys

import pytest
from stereo_normal_ros.ros import matcher_config, triangulation_config
from stereo_normal_ros.ros.parameter_file import (
    flat_parameters, load_node_parameters, node_parameters, WILDCARD)
from stereo_normal_ros.ros.parameter_spec import expand
from stereo_normal_ros.ros.rig_config import RIG_PARAMETERS
from waiting import HANG_GUARD_S
import yaml

CONFIG = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'stereo_normal.yaml'
NODES = {triangulation_config.NODE_NAME: triangulation_config.PARAMETERS,
         matcher_config.NODE_NAME: matcher_config.PARAMETERS}


def _rig_names(camera_names):
    return [spec.name for spec in expand(RIG_PARAMETERS, camera_names)]


def test_a_node_gets_the_wildcard_section_with_its_own_over_it():
    document = {'/**': {'ros__parameters': {'a': 1, 'cameras': {'x': {'p': [1.0]}}}},
                'other': {'ros__parameters': {'a': 3}},
                'node': {'ros__parameters': {'a': 2, 'cameras': {'y': {'p': [2.0]}}}}}
    assert node_parameters(document, 'node') == {
        'a': 2, 'cameras': {'x': {'p': [1.0]}, 'y': {'p': [2.0]}}}
    assert node_parameters(document, 'someone') == {'a': 1, 'cameras': {'x': {'p': [1.0]}}}
    assert flat_parameters(node_parameters(document, 'node')) == {
        'a': 2, 'cameras.x.p': [1.0], 'cameras.y.p': [2.0]}
    with pytest.raises(ValueError, match='x.yaml has no "node: ros__parameters:" section'):
        node_parameters({'other': {'ros__parameters': {}}}, 'node', source='x.yaml')


def test_the_shipped_file_gives_the_rig_once_and_each_node_only_its_own_keys():
    document = yaml.safe_load(CONFIG.read_text())
    assert list(document) == [WILDCARD, *NODES]
    rig = flat_parameters(document[WILDCARD]['ros__parameters'])
    assert sorted(rig) == sorted(_rig_names(rig['camera_names']))
    for node, specs in NODES.items():
        own = flat_parameters(document[node]['ros__parameters'])
        assert not set(own) & set(rig), node
        declared = {spec.name for spec in expand(specs, rig['camera_names'])}
        assert set(own) <= declared, sorted(set(own) - declared)
        assert set(flat_parameters(load_node_parameters(CONFIG, node))) == set(own) | set(rig)


_PRINT_BOTH = """
import json, sys
import rclpy
from stereo_normal_ros.ros.matcher_node import MatcherNode
from stereo_normal_ros.ros.triangulation_node import TriangulationNode
rclpy.init(args=sys.argv)
nodes = [TriangulationNode(warm_up_kernel=False), MatcherNode()]
print(json.dumps({node.get_name(): {name: node.get_parameter(name).value
                                    for name in node.declared} for node in nodes}))
for node in nodes:
    node.destroy_node()
rclpy.try_shutdown()
"""


def test_both_nodes_started_with_the_shipped_file_get_the_same_rig():
    # Real nodes, rclpy parsing the file: the rig is only in the /** section.
    result = subprocess.run(
        [sys.executable, '-c', _PRINT_BOTH, '--ros-args', '--params-file', str(CONFIG)],
        capture_output=True, text=True, timeout=HANG_GUARD_S,
        env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert result.returncode == 0, result.stderr
    values = json.loads(result.stdout.strip().splitlines()[-1])
    triangulation = values[triangulation_config.NODE_NAME]
    matcher = values[matcher_config.NODE_NAME]
    document = yaml.safe_load(CONFIG.read_text())
    rig = flat_parameters(document[WILDCARD]['ros__parameters'])
    assert triangulation['camera_names'] == ['left', 'right', 'top']
    names = _rig_names(triangulation['camera_names'])
    for name in names:
        assert triangulation[name] == matcher[name] == rig[name], name
    # Each node's own section reaches only that node.
    assert triangulation['min_range_m'] == 0.5
    assert matcher['max_disparity_px'] == 256.0 and 'max_disparity_px' not in triangulation
    # Every declared parameter is a spec's, in the specs' order.
    for node, specs in NODES.items():
        assert list(values[node]) == [s.name for s in expand(specs, rig['camera_names'])]
