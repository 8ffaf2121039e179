# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The static type check: mypy over the whole package, configured in setup.cfg."""

from background import CHECKS


def test_mypy_passes_over_the_package():
    # Started when the suite was collected (background.py), its cache in a fresh
    # folder of the test run: it reads the sources as they are and leaves nothing
    # behind in the package.
    result = CHECKS['mypy'].result()
    assert result.returncode == 0, result.stdout + result.stderr
