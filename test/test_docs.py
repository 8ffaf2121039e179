# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The documentation builds without a warning, and each node's page lists every parameter."""

import html
import pathlib
import re

from background import CHECKS
import pytest
import rclpy
from stereo_normal_ros.ros.matcher_node import MatcherNode
from stereo_normal_ros.ros.triangulation_node import TriangulationNode

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = PACKAGE_ROOT / 'doc'
CONFIG = PACKAGE_ROOT / 'config' / 'stereo_normal.yaml'
# node class, keyword arguments, its page in the built HTML
NODES = {
    'triangulation': (TriangulationNode, {'warm_up_kernel': False},
                      'nodes/triangulation_node.html'),
    'matcher': (MatcherNode, {}, 'nodes/matcher_node.html'),
}
_TABLE = re.compile(r'<table[^>]*class="[^"]*\bparameter-table\b[^"]*"[^>]*>(.*?)</table>',
                    re.DOTALL)
_CODE = re.compile(r'<code[^>]*>(.*?)</code>', re.DOTALL)
# What rclpy declares on every node.
ROS_NODE_PARAMETERS = ('use_sim_time', 'start_type_description_service')


@pytest.fixture(scope='module')
def built_docs():
    """Build doc/ as HTML with warnings as errors; return (the build, the output dir)."""
    # Started when the suite was collected (background.py), into a folder of the test run.
    check = CHECKS['docs']
    return check.result(), check.folder / 'html'


def _literals(fragment):
    """Return the texts of the inline literals of an HTML fragment."""
    return {html.unescape(re.sub(r'<[^>]+>', '', code)).strip()
            for code in _CODE.findall(fragment)}


def _declared_parameters(node_class, kwargs):
    """Start the real node on the shipped parameters; return its names, per camera generic."""
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(CONFIG)])
    try:
        node = node_class(context=context, **kwargs)
        try:
            names = list(node.list_parameters([], 0).names)
            cameras = list(node.get_parameter('camera_names').value)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    generic = set()
    for name in names:
        if name in ROS_NODE_PARAMETERS:
            continue
        for camera in cameras:
            name = name.replace(f'cameras.{camera}.', 'cameras.<camera>.')
            name = name.replace(f'/{camera}/', '/<camera>/')
        generic.add(name)
    return cameras, generic


def test_the_documentation_builds_without_a_warning(built_docs):
    result, output = built_docs
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stderr == ''
    for page in ('index.html', 'nodes/triangulation_node.html', 'nodes/matcher_node.html',
                 'theory/index.html', 'tutorials/index.html', 'benchmarks/index.html'):
        assert (output / page).is_file(), page


@pytest.mark.parametrize('which', sorted(NODES))
def test_every_declared_parameter_is_in_the_page_of_its_node(built_docs, which):
    result, output = built_docs
    assert result.returncode == 0, result.stdout + result.stderr
    node_class, kwargs, page = NODES[which]
    text = (output / page).read_text(encoding='utf-8')
    tables = _TABLE.findall(text)
    assert len(tables) == 1, f'{page}: {len(tables)} generated parameter tables'
    in_table = _literals(tables[0])
    cameras, declared = _declared_parameters(node_class, kwargs)
    assert len(cameras) >= 3 and 'cameras.<camera>.position' in declared
    # The standard QoS override parameters are ROS's own, documented beside the table.
    overrides = {name for name in declared if name.startswith('qos_overrides.')}
    missing = sorted(declared - overrides - in_table)
    assert missing == [], f'{page} lacks parameters its node declares: {", ".join(missing)}'
    missing = sorted(overrides - _literals(text))
    assert missing == [], f'{page} lacks the QoS override parameters {", ".join(missing)}'
