# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The three rooms of the package and the one-way arrows between them."""

import ast
import pathlib
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / 'stereo_normal_ros'
# Top-level names that are ROS: the client library, message and service
# packages, and the ROS tooling libraries.
_ROS_PREFIXES = ('rclpy', 'rcl_', 'rosidl', 'rosbags', 'rosbag2', 'ament_', 'launch',
                 'builtin_interfaces')
_ROS_SUFFIXES = ('_msgs', '_srvs', '_interfaces')


def _imports(path):
    """Yield (line, imported module name) for every import of a Python file."""
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module
        elif isinstance(node, ast.ImportFrom):
            yield node.lineno, '.' * node.level + (node.module or '')


def _is_ros(module):
    top = module.split('.')[0]
    return top.startswith(_ROS_PREFIXES) or top.endswith(_ROS_SUFFIXES)


def _violations(room, forbidden):
    found = []
    for path in sorted((PACKAGE / room).rglob('*.py')):
        for line, module in _imports(path):
            why = forbidden(module)
            if why:
                found.append(f'{path.relative_to(PACKAGE.parent)}:{line} imports {module} '
                             f'({why})')
    return found


def _core_forbidden(module):
    if module.startswith('.'):
        return 'relative imports hide where an arrow points'
    if _is_ros(module):
        return 'the maths imports no ROS'
    if module.startswith('stereo_normal_ros.') and not module.startswith(
            'stereo_normal_ros.core'):
        return 'the maths imports nothing outside core'
    return ''


def _ros_forbidden(module):
    if module.startswith('.'):
        return 'relative imports hide where an arrow points'
    if module.startswith('stereo_normal_ros.tools'):
        return 'the ROS adapter imports no tool'
    return ''


def test_every_module_lives_in_a_room():
    loose = sorted(p.name for p in PACKAGE.glob('*.py')
                   if p.name not in ('__init__.py', '__main__.py'))
    assert loose == [], f'modules outside core/, ros/ and tools/: {loose}'
    for room in ('core', 'ros', 'tools'):
        assert (PACKAGE / room / '__init__.py').is_file()


def test_the_maths_imports_no_ros_and_nothing_outside_core():
    assert _violations('core', _core_forbidden) == []


def test_the_ros_adapter_imports_no_tool():
    assert _violations('ros', _ros_forbidden) == []


@pytest.mark.parametrize('module, expected', [
    ('rclpy.node', 'the maths imports no ROS'),
    ('sensor_msgs.msg', 'the maths imports no ROS'),
    ('rcl_interfaces.msg', 'the maths imports no ROS'),
    ('stereo_normal_ros.ros.pointcloud', 'the maths imports nothing outside core'),
    ('stereo_normal_ros.tools.scene', 'the maths imports nothing outside core'),
    ('numpy', ''),
    ('stereo_normal_ros.core.geometry', ''),
])
def test_the_core_rule_tells_a_forbidden_import(module, expected):
    assert _core_forbidden(module) == expected


def test_the_ros_rule_tells_a_forbidden_import():
    assert _ros_forbidden('stereo_normal_ros.tools.demo') == 'the ROS adapter imports no tool'
    assert _ros_forbidden('stereo_normal_ros.core.geometry') == ''


def test_importing_the_core_and_the_config_loads_no_ros():
    modules = sorted('.'.join(p.relative_to(PACKAGE.parent).with_suffix('').parts)
                     for p in (PACKAGE / 'core').rglob('*.py') if p.stem != '__init__')
    code = ('import sys, stereo_normal_ros, stereo_normal_ros.ros.triangulation_config, '
            'stereo_normal_ros.ros.matcher_config, stereo_normal_ros.ros.parameter_spec, '
            'stereo_normal_ros.ros.reporting, '
            + ', '.join(modules) + '; '
            "print(sorted({m.split('.')[0] for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'sensor_msgs', 'std_msgs', 'rcl_interfaces', 'rosbags')}))")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == '[]'
