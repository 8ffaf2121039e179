# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Test-wide setup: keep DDS on loopback, in a free domain of this test run's own."""

import pathlib
import sys

from stereo_normal_ros.tools.ros_env import configure_ros_environment, domain_note

# Set before anything imports rclpy; every subprocess a test starts inherits the
# domain (the ROS_DOMAIN_ID the caller exported is never used).
configure_ros_environment()
# The shared test helpers (ros_harness) live beside this file.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


def pytest_report_header(config):
    """Say in the session header which ROS domain the suite runs in."""
    return f'stereo_normal_ros tests: {domain_note()}'


def pytest_collection_finish(session):
    """Start the static checks that the collected tests use, in the background."""
    import background
    background.start_for(session.items)


def pytest_unconfigure(config):
    """Stop the background checks still running; remove their temporary folder."""
    import background
    background.stop_all()
