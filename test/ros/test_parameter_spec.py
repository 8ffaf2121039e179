# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The parameter specs: one per parameter, the range checks and the docs tables from them."""

from dataclasses import fields

import pytest
from stereo_normal_ros.core.matching import MatcherConfig
from stereo_normal_ros.ros import matcher_config, triangulation_config
from stereo_normal_ros.ros.parameter_spec import (
    check_ranges, expand, KINDS, ParameterSpec, rst_table)
from stereo_normal_ros.ros.rig_config import RIG_PARAMETERS
from stereo_normal_ros.ros.tracks import DRIFT_MIN_TRACKS

NODES = {'triangulation': triangulation_config.PARAMETERS, 'matcher': matcher_config.PARAMETERS}


@pytest.mark.parametrize('node', sorted(NODES))
def test_every_spec_is_named_once_and_the_per_camera_ones_come_last(node):
    specs = NODES[node]
    names = [spec.name for spec in specs]
    assert len(set(names)) == len(names)
    assert all(spec.kind in KINDS for spec in specs)
    per_camera = [spec.per_camera for spec in specs]
    assert per_camera == sorted(per_camera)
    assert all('{camera}' in spec.description for spec in specs if spec.per_camera)


def test_both_nodes_use_the_one_set_of_rig_specs():
    for specs in NODES.values():
        for rig in RIG_PARAMETERS:
            assert any(spec is rig for spec in specs), rig.name
    names = {spec.name for spec in RIG_PARAMETERS}
    assert names == {'camera_names', 'triangulation_pair', 'cameras.{camera}.position',
                     'optical_axis', 'image_x_axis', 'normal_tolerance'}


def test_a_spec_refuses_a_default_of_another_kind_or_outside_its_range():
    with pytest.raises(ValueError, match='no double'):
        ParameterSpec('x', 'double', 1, 'an integer default for a double')
    with pytest.raises(ValueError, match='outside'):
        ParameterSpec('x', 'integer', 0, 'below its range', low=1, high=3)
    with pytest.raises(ValueError, match='kind must be one of'):
        ParameterSpec('x', 'float', 1.0, 'no such kind')
    with pytest.raises(ValueError, match='only integer and double'):
        ParameterSpec('x', 'string', 'a', 'a string with a range', low=0, high=1)


def test_per_camera_specs_are_filled_in_camera_by_camera():
    specs = expand(matcher_config.PARAMETERS, ['a', 'b'])
    assert [s.name for s in specs][-2:] == ['cameras.a.position', 'cameras.b.position']
    assert specs[-1].description == 'projection centre of camera b, base frame, m'


def test_the_range_check_names_the_parameter_the_range_and_the_value():
    specs = triangulation_config.PARAMETERS
    with pytest.raises(ValueError, match=r'max_range_m must be a number in \[1e-06, 1e\+12\], '
                                         r'got 0\.0'):
        check_ranges(specs, {'max_range_m': 0.0})
    with pytest.raises(ValueError, match=r'correction_iterations must be an integer in '
                                         r'\[0, 100\], got -1'):
        check_ranges(specs, {'correction_iterations': -1})
    with pytest.raises(ValueError, match='got nan'):
        check_ranges(specs, {'pixel_noise_px': float('nan')})
    with pytest.raises(ValueError, match='must be an integer'):
        check_ranges(specs, {'drift_window_tracks': 500.0})
    check_ranges(specs, {'max_range_m': 100, 'correction_iterations': 3})   # int for float


def test_the_drift_window_starts_where_the_drift_monitor_does():
    [spec] = [s for s in triangulation_config.PARAMETERS if s.name == 'drift_window_tracks']
    assert spec.low == DRIFT_MIN_TRACKS


def test_the_matcher_specs_have_matcher_config_defaults_and_its_ranges():
    specs = {spec.name: spec for spec in matcher_config.PARAMETERS}
    defaults = MatcherConfig()
    for field in fields(MatcherConfig):
        spec = specs[field.name]
        assert spec.default == getattr(defaults, field.name), field.name
        if spec.kind not in ('integer', 'double'):
            assert spec.low is None, field.name
            continue
        assert spec.low is not None, field.name
        # The ends are accepted by MatcherConfig, a step beyond them is not (the
        # disparities only at the end that leaves min below max).
        ends = {'min_disparity_px': ((spec.low, -1),), 'max_disparity_px': ((spec.high, 1),)}
        # The row search's step may not exceed the patch radius: each end of
        # one is tried with the other where it allows every value.
        companion = {'search_step_px': {'patch_radius_px': specs['patch_radius_px'].high},
                     'patch_radius_px': {'search_step_px': specs['search_step_px'].low}}
        others = companion.get(field.name, {})
        for end, beyond in ends.get(field.name, ((spec.low, -1), (spec.high, 1))):
            MatcherConfig(**{field.name: end}, **others)
            outside = end + beyond * (1 if spec.kind == 'integer' else max(abs(end) * 1e-3, 1e-3))
            with pytest.raises(ValueError, match=field.name):
                MatcherConfig(**{field.name: outside}, **others)
            with pytest.raises(ValueError, match=field.name):
                check_ranges(specs.values(), {field.name: outside})


def test_the_matcher_range_check_comes_before_the_core_and_reads_the_same():
    values = {'camera_names': ['l', 'r'], 'triangulation_pair': ['l', 'r'],
              'cameras.l.position': [0.0, 0.1, 0.0], 'cameras.r.position': [0.0, -0.1, 0.0],
              'optical_axis': [1.0, 0.0, 0.0], 'image_x_axis': [0.0, -1.0, 0.0]}
    assert matcher_config.matcher_config_from_parameters(values).mono16_bit_depth == 16
    with pytest.raises(ValueError, match=r'mono16_bit_depth must be an integer in \[9, 16\]'):
        matcher_config.matcher_config_from_parameters({**values, 'mono16_bit_depth': 8})
    with pytest.raises(ValueError, match=r'max_features must be an integer in \[1, 1000000\]'):
        matcher_config.matcher_config_from_parameters({**values, 'max_features': 0})


@pytest.mark.parametrize('node', sorted(NODES))
def test_the_docs_table_has_a_row_per_parameter_of_six_cells(node):
    specs = NODES[node]
    lines = rst_table(specs).splitlines()
    assert lines[:3] == ['.. list-table::', '   :header-rows: 1', '']
    rows, row = [], None
    for line in lines[3:]:
        if line.startswith('   * - '):
            row = [line[len('   * - '):]]
            rows.append(row)
        else:
            assert line.startswith('     -'), line
            row.append(line[len('     - '):])
    assert rows[0] == ['Name', 'Type', 'Default', 'Range', 'Read-only', 'Description']
    assert len(rows) == len(specs) + 1 and all(len(r) == 6 for r in rows)
    for spec, (name, kind, default, limits, read_only, text) in zip(specs, rows[1:]):
        assert name == f'``{spec.name}``' and kind == spec.kind
        assert default == ('(required)' if spec.default is None else default)
        assert limits == spec.range_text()
        assert read_only == ('yes' if spec.read_only else 'no')
        # reStructuredText markup in a description is escaped (|cos| is no substitution).
        assert text.replace('\\', '') == spec.description
        assert all(text[i - 1] == '\\' for i, c in enumerate(text) if c in '|*`_')
    assert rows[1 + [s.name for s in specs].index('normal_tolerance')][2:4] == [
        '``1e-06``', '[0, 0.5]']
