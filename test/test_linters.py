# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The ament linters and the licence check over the package's sources."""

import pathlib
import shutil
import subprocess

from background import CHECKS, flake8_errors
import pytest

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]

# flake8 and pep257 run over background.SOURCES from the package root, started
# when the suite was collected (background.py).


@pytest.mark.linter
def test_flake8():
    rc, errors = flake8_errors()
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257():
    result = CHECKS['pep257'].result()
    print(result.stdout + result.stderr)
    assert result.returncode == 0, 'Found docstring style errors (see the output above)'


@pytest.mark.linter
def test_every_file_carries_copyright_and_licence():
    reuse = shutil.which('reuse') or str(pathlib.Path(__import__('sys').executable).parent
                                         / 'reuse')
    result = subprocess.run([reuse, '--root', str(PACKAGE_ROOT), 'lint'],
                            capture_output=True, text=True, cwd=PACKAGE_ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
