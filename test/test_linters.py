# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The ament linters and the licence check over the package's sources."""

import pathlib
import shutil
import subprocess

from ament_flake8.main import main_with_errors as flake8_main
from ament_pep257.main import main as pep257_main
import pytest

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
SOURCES = ['stereo_normal_ros', 'test', 'launch', 'setup.py']


@pytest.fixture
def in_package_root(monkeypatch):
    monkeypatch.chdir(PACKAGE_ROOT)


@pytest.mark.linter
def test_flake8(in_package_root):
    rc, errors = flake8_main(argv=SOURCES)
    assert rc == 0, f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257(in_package_root):
    rc = pep257_main(argv=SOURCES)
    assert rc == 0, 'Found docstring style errors (see the output above)'


@pytest.mark.linter
def test_every_file_carries_copyright_and_licence():
    reuse = shutil.which('reuse') or str(pathlib.Path(__import__('sys').executable).parent
                                         / 'reuse')
    result = subprocess.run([reuse, '--root', str(PACKAGE_ROOT), 'lint'],
                            capture_output=True, text=True, cwd=PACKAGE_ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
