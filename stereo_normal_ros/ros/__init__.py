# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The ROS adapter: messages <-> arrays, parameters -> config, the nodes and their handlers.

Imports rclpy, the message packages and :mod:`stereo_normal_ros.core`;
never :mod:`stereo_normal_ros.tools`.
"""
