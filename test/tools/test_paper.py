# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The paper's experiment, reproduced."""

import json

import numpy as np
import pytest

from stereo_normal_ros.tools import cli
from stereo_normal_ros.tools.paper import reproduce


def test_solution18_exact_on_all_rigs_photogrammetric_only_on_level_ones():
    rows = reproduce()
    assert [row['rig'] for row in rows] == [1, 2, 3, 4, 5]
    for row in rows:
        assert row['error_solution18_mm'] < 1e-11
    for row in rows[:3]:
        assert row['error_photogrammetric_mm'] > 100.0     # hundreds of millimetres
    for row in rows[3:]:
        assert row['error_photogrammetric_mm'] < 1e-11
    # The optical axis of each rig is orthogonal to its base and to the Y axis.
    for row in rows:
        base = np.subtract(row['camera_2'], row['camera_1'])
        axis = np.array(row['optical_axis'])
        assert abs(axis @ base) < 1e-12 and abs(axis[1]) < 1e-15
        assert np.linalg.norm(axis) == pytest.approx(1.0)


def test_reproduce_paper_command_prints_table_and_json(capsys, monkeypatch):
    monkeypatch.setattr(cli, 'COMMAND_MODULES', ('stereo_normal_ros.tools.paper',))
    assert cli.main(['reproduce-paper']) == 0
    table = capsys.readouterr().out
    assert 'photogr. error mm' in table
    assert len([line for line in table.splitlines() if line[:3].strip().isdigit()]) == 5
    assert cli.main(['reproduce-paper', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {'camera_1', 'camera_2', 'optical_axis', 'error_solution18_mm',
            'error_photogrammetric_mm'} <= set(rows[0])
    assert rows == json.loads(json.dumps(reproduce()))
