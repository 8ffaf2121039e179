# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The launch arguments of the package's managed nodes, declared once for every launch file.

``launch/stereo_normal.launch.py`` and ``launch/stereo_pipeline.launch.py``
take the same arguments first, as a rover stack's launch does
(:data:`LIFECYCLE_ARGUMENTS`: ``params_file``, ``namespace``,
``use_sim_time``, ``autostart``, ``log_level``), hand them to each node they
start in the same way (:func:`node_options`), and take ``fastdds_profile``
last, the Fast DDS profile of the processes they start
(:func:`with_fastdds_profile`).

``launch`` and ``launch_ros`` are imported when a function is called, that is
under ``ros2 launch``: importing this module needs neither. The launch files
import it from the installed package, beside the nodes' own modules.
"""

import os
from typing import Any

__all__ = ['LAUNCH_PID_VARIABLE', 'LIFECYCLE_ARGUMENTS', 'SIGTERM_TIMEOUT_S',
           'lifecycle_arguments', 'node_options', 'with_fastdds_profile']

#: The arguments every launch file of the package takes first, in this order.
LIFECYCLE_ARGUMENTS = ('params_file', 'namespace', 'use_sim_time', 'autostart', 'log_level')

#: How long launch waits after a Ctrl-C before it sends a node SIGTERM, s (launch's own: 5).
SIGTERM_TIMEOUT_S = 1.0

#: The environment variable that gives each node the pid of the ``ros2 launch`` process
#: (:func:`node_options`): a node ends when that process is gone (ros/runtime.py).
LAUNCH_PID_VARIABLE = 'STEREO_NORMAL_ROS_LAUNCH_PID'


def _shared(*parts: str) -> str:
    """Return the path of a file installed in the package's share directory."""
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('stereo_normal_ros'), *parts)


def lifecycle_arguments(params_description: str, nodes: str) -> list[Any]:
    """
    Declare the :data:`LIFECYCLE_ARGUMENTS`, in that order.

    Parameters
    ----------
    params_description : str
        The description of ``params_file`` (what the file holds).
    nodes : str
        What the arguments apply to, as the descriptions name it
        (``'the node'``, ``'both nodes'``).

    Returns
    -------
    list of launch.actions.DeclareLaunchArgument
        ``params_file`` (default: the package's ``config/stereo_normal.yaml``),
        ``namespace`` (empty), ``use_sim_time`` (``false``), ``autostart``
        (``true``), ``log_level`` (``info``).

    """
    from launch.actions import DeclareLaunchArgument
    return [
        DeclareLaunchArgument(
            'params_file', default_value=_shared('config', 'stereo_normal.yaml'),
            description=params_description),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description=f'namespace of {nodes} (and of the relative topics)'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false',
            description=f'true: run {nodes} on the /clock topic (ros2 bag play --clock)'),
        DeclareLaunchArgument(
            'autostart', default_value='true',
            description=f'true: configure and activate {nodes} at start; false: leave '
                        f'{nodes} unconfigured for a lifecycle manager (or ros2 lifecycle '
                        'set)'),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            description=f'logging level of {nodes} (debug, info, warn, error, fatal)'),
    ]


def node_options(*parameters: Any) -> dict[str, Any]:
    """
    Return the keyword arguments of a ``launch_ros.actions.Node`` that the lifecycle arguments set.

    ``namespace``; ``parameters``: the ``params_file``, then ``use_sim_time``
    and ``autostart`` typed as the nodes declare them (bool), then
    `parameters`; ``ros_arguments``: the ``log_level``; ``output``: the
    screen; ``sigterm_timeout``: :data:`SIGTERM_TIMEOUT_S` (launch's
    ``sigterm_timeout:=S`` still sets it); ``additional_env``:
    :data:`LAUNCH_PID_VARIABLE`, this process's pid (the launch file runs in
    the ``ros2 launch`` process).

    On a terminal's Ctrl-C, ``ros2 launch`` sends its processes no SIGINT
    of its own (the terminal signalled them) and a SIGTERM once
    ``sigterm_timeout`` has passed. A Ctrl-C that comes while launch is
    starting the nodes misses those it starts after it, and one during a
    node's interpreter start-up (before the package's first instruction) can
    be lost in Python's own import machinery: such a node would run on for
    launch's 5 s. The nodes take SIGTERM as they take SIGINT and end well
    within a second of either (0.64 s the slowest of the sigint-probe's runs
    at a load of 3-7), so escalating after 1 s ends those about a second
    after the Ctrl-C and changes nothing for the others.

    The same Ctrl-C can also end ``ros2 launch`` itself while a node it had
    just spawned is not yet in its books: launch exits and nobody would stop
    that node. Given the launch's pid, the node's run loop sees that the
    process is gone and shuts the node down as after a signal.
    """
    from launch.substitutions import LaunchConfiguration
    from launch_ros.parameter_descriptions import ParameterValue
    lifecycle = {
        'use_sim_time': ParameterValue(LaunchConfiguration('use_sim_time'), value_type=bool),
        'autostart': ParameterValue(LaunchConfiguration('autostart'), value_type=bool)}
    return {
        'namespace': LaunchConfiguration('namespace'),
        'parameters': [LaunchConfiguration('params_file'), lifecycle, *parameters],
        'ros_arguments': ['--log-level', LaunchConfiguration('log_level')],
        'output': 'screen',
        'sigterm_timeout': LaunchConfiguration('sigterm_timeout', default=str(SIGTERM_TIMEOUT_S)),
        'additional_env': {LAUNCH_PID_VARIABLE: str(os.getpid())},
    }


def with_fastdds_profile(actions: list[Any]) -> list[Any]:
    """
    Declare ``fastdds_profile`` and return it with `actions`, which the profile reaches.

    The default is the package's ``config/fastdds_large_images.xml``;
    ``none`` (or ``''``, which ros2 launch's command line cannot pass) sets
    no profile, and the processes run on Fast DDS's defaults. The actions go
    in a scoped group: the profile reaches the processes they start, not
    those of a launch file that includes this one.
    """
    from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
    from launch.conditions import IfCondition
    from launch.substitutions import (
        AndSubstitution, LaunchConfiguration, NotEqualsSubstitution)
    fastdds_profile = LaunchConfiguration('fastdds_profile')
    with_profile = IfCondition(AndSubstitution(NotEqualsSubstitution(fastdds_profile, ''),
                                               NotEqualsSubstitution(fastdds_profile, 'none')))
    return [
        DeclareLaunchArgument(
            'fastdds_profile', default_value=_shared('config', 'fastdds_large_images.xml'),
            description='Fast DDS XML profile of the processes started here (default: the '
                        'shipped large-image transports); none: Fast DDS defaults'),
        GroupAction(scoped=True, actions=[
            SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', fastdds_profile,
                                   condition=with_profile),
            *actions]),
    ]
