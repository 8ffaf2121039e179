# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The static type check: mypy over the whole package, configured in setup.cfg."""

import pathlib
import subprocess
import sys

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_mypy_passes_over_the_package(tmp_path):
    # The cache goes to a fresh directory, so the check reads the sources as they are
    # and leaves nothing behind in the package.
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', str(PACKAGE_ROOT / 'setup.cfg'),
         '--cache-dir', str(tmp_path / 'mypy_cache'), 'stereo_normal_ros'],
        capture_output=True, text=True, cwd=PACKAGE_ROOT, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
