# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The package's executables, quiet on Ctrl-C from their first instruction on.

``ros2 run stereo_normal_ros triangulation_node``, ``stereo_matcher_node``
and ``stereo_pipeline_node`` (both nodes in one process) start here. The
console script imports this module before anything else, and importing it
installs a SIGINT and SIGTERM handler at once: until the node's
run loop takes over (:func:`stereo_normal_ros.ros.runtime.run_node`), a signal
ends the process at once with exit code 0. Nothing exists yet that would need
shutting down, and numpy, numba and rclpy take seconds to import on a busy
machine: a Ctrl-C then must not print a ``KeyboardInterrupt`` traceback.
This module imports nothing heavy itself; the node modules are imported by
the functions below, after the handler is in place.

``python -m stereo_normal_ros.ros.executables <executable> [--ros-args ...]``
runs an executable the same way without an install (the package's tools
start their nodes so).
"""

import os
import signal
import sys
from typing import NoReturn


def _exit_at_once(signum: int, frame: object) -> None:
    """End the process with exit code 0: nothing has been started yet."""
    os._exit(0)


def install_early_signal_handlers() -> None:
    """Make SIGINT and SIGTERM end the process quietly (exit code 0) from now on."""
    signal.signal(signal.SIGINT, _exit_at_once)
    signal.signal(signal.SIGTERM, _exit_at_once)


# At import, before the console script imports anything else of the package.
install_early_signal_handlers()


def exit_now(code: int) -> NoReturn:
    """
    End the process with ``code`` once the node is shut down, without the interpreter's teardown.

    The node has destroyed itself and shut rclpy down by then. What is left
    is Python's finalisation (hundreds of modules, numba's and LLVM's among
    them: up to a second on a busy machine) and, early in a run, a kernel
    compilation in a daemon thread: neither may delay the exit.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def triangulation_node() -> NoReturn:
    """Run the triangulation node (executable ``triangulation_node``)."""
    from stereo_normal_ros.ros.triangulation_node import main
    exit_now(main())


def stereo_matcher_node() -> NoReturn:
    """Run the keypoint matcher node (executable ``stereo_matcher_node``)."""
    from stereo_normal_ros.ros.matcher_node import main
    exit_now(main())


def stereo_pipeline_node() -> NoReturn:
    """Run the matcher and the triangulation node in one process (``stereo_pipeline_node``)."""
    from stereo_normal_ros.ros.pipeline_node import main
    exit_now(main())


#: The executables by name, as ``setup.py`` installs them.
EXECUTABLES = {'triangulation_node': triangulation_node,
               'stereo_matcher_node': stereo_matcher_node,
               'stereo_pipeline_node': stereo_pipeline_node}


def run_by_name(argv: list) -> NoReturn:
    """Run the executable ``argv[1]`` with the arguments after it (``python -m`` this module)."""
    name = argv[1] if len(argv) > 1 else ''
    if name not in EXECUTABLES:
        print('usage: python -m stereo_normal_ros.ros.executables '
              f'{{{",".join(EXECUTABLES)}}} [--ros-args ...]', file=sys.stderr)
        exit_now(2)
    # rclpy reads the ROS arguments from sys.argv, as under the installed script.
    del argv[1]
    EXECUTABLES[name]()


if __name__ == '__main__':
    run_by_name(sys.argv)
