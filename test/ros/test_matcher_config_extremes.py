# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The matcher's float parameters at their extremes: refused, or a config of finite numbers."""

import math

import numpy as np
import pytest
from ros_harness import CONFIG

from stereo_normal_ros.ros.frame_matching import track_settings
from stereo_normal_ros.ros.matcher_config import (
    matcher_config_from_parameters, NODE_NAME, PARAMETERS)
from stereo_normal_ros.ros.parameter_file import flat_parameters, load_node_parameters

_EXTREMES = [1.8e308, -1.8e308, 1.7e308, -1.7e308, 1e308, 1e200, 5e-324, -5e-324, 2.2e-308,
             1e-310, 0.0, -0.0]
_VECTORS = [[1e308, 1e308, 1e308], [0.0, -1e308, -1e308], [1e308, -1e308, 5e-324],
            [1.7e308, 0.0, 0.0], [5e-324, 5e-324, 5e-324], [1e-310, 0.0, 0.0],
            [0.30, 1e308, 0.80], [0.30, 1e-300, 0.80], [0.30, 1e154, 0.80],
            [1e154, 1e154, 1e154], [1.8e308, 0.0, 0.0]]


def _defaults():
    return flat_parameters(load_node_parameters(CONFIG, NODE_NAME))


def _float_names(values):
    specs = {spec.name: spec for spec in PARAMETERS}
    names = []
    for name in values:
        template = 'cameras.{camera}.position' if name.startswith('cameras.') else name
        spec = specs.get(template)
        if spec is not None and spec.kind in ('double', 'double_array') and not spec.read_only:
            names.append((name, spec.kind))
    return names


def _finite_config(config):
    numbers = [*config.pair_direction]
    for line in config.track_lines:
        numbers += [*line.direction, line.baseline_ratio]
    for settings in track_settings(config):
        numbers += [settings.min_disparity_px, settings.max_disparity_px]
    return all(math.isfinite(float(v)) for v in numbers)


def test_every_float_parameter_at_its_extremes_is_refused_or_finite():
    defaults = _defaults()
    tried = refused = 0
    for name, kind in _float_names(defaults):
        for value in (_EXTREMES if kind == 'double' else _VECTORS):
            tried += 1
            try:
                config = matcher_config_from_parameters({**defaults, name: value})
            except ValueError as exc:
                assert str(exc), (name, value)
                refused += 1
                continue
            assert _finite_config(config), (name, value)
            assert np.isclose(np.linalg.norm(config.pair_direction), 1.0), (name, value)
    assert tried > 100 and 0 < refused < tried, (tried, refused)


@pytest.mark.parametrize('value', [[1e308, 1e308, 1e308], [0.0, -1e308, -1e308]])
def test_the_reported_axis_overflows_are_refused(value):
    with pytest.raises(ValueError, match='image_x_axis.*overflows'):
        matcher_config_from_parameters({**_defaults(), 'image_x_axis': value})
