# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
How the package's nodes run as processes: signals, memory, warnings, the spin loop.

The executables (``triangulation_node``, ``stereo_matcher_node``,
``stereo_pipeline_node``) call :func:`run_node` from their ``main()``.
"""

import ctypes
import ctypes.util
import os
import signal
import sys
import time
import warnings

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

__all__ = ['linger', 'retain_freed_memory', 'route_warnings_to', 'run_node']

_LOG_THROTTLE_S = 5.0
#: After a lifecycle shutdown, how long the node still answers (the transition's response).
_FINALIZED_LINGER_S = 0.3


# glibc mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def retain_freed_memory(mmap_threshold=32 * 2 ** 20, trim_threshold=128 * 2 ** 20):
    """
    Make glibc keep freed memory for reuse instead of returning it at once.

    Every message allocates buffers of a few hundred kB to MB (the incoming
    cloud, the output cloud); above glibc's mmap threshold each is mapped
    anew and page-faulted on every message. Raising the thresholds, as ROS 2
    real-time guides recommend, lets the process reuse its heap. Process-wide,
    so only the node's ``main`` calls it. Returns whether it took effect
    (False where the C library is not glibc).
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold))) and \
        bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))


def route_warnings_to(logger):
    """Send Python warnings (numpy's RuntimeWarning among them) to ``logger``, once each."""
    def show(message, category, filename, lineno, file=None, line=None):
        logger.warn(f'{category.__name__}: {message} ({os.path.basename(filename)}:{lineno})',
                    throttle_duration_sec=_LOG_THROTTLE_S)
    warnings.showwarning = show


def linger(executor, seconds):
    """Spin ``executor`` for ``seconds`` more (rclpy's answers on their way out)."""
    deadline = time.monotonic() + seconds
    while rclpy.ok() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=max(0.0, deadline - time.monotonic()))


class _Interrupts:
    """
    SIGINT without KeyboardInterrupt: the first asks for shutdown, the rest are ignored.

    ``ros2 launch`` forwards a terminal's Ctrl-C to the node, which got its
    own already: two SIGINTs in quick succession. rclpy's handler shuts the
    context down (so spinning ends with ExternalShutdownException) and then
    calls this one, which never raises into whatever Python code runs then
    (``destroy_node`` among others).
    """

    def __init__(self):
        self.count = 0

    def __call__(self, signum, frame):
        self.count += 1


def run_node(make_node, node_name, *, args=None, prepare=None):
    """
    Run a node until shutdown: the ``main()`` of the package's executables.

    ``rclpy.init``, ``make_node()``, spin until a signal or the node's
    lifecycle ``shutdown`` (``node.finalized``), then destroy and shut down. SIGINT
    never raises KeyboardInterrupt (see :class:`_Interrupts`); SIGTERM shuts
    down through rclpy. A ``ValueError`` from ``make_node`` is a configuration
    mistake: one line on stderr and exit code 1.

    Parameters
    ----------
    make_node : callable
        Returns the node, or a tuple of nodes spun by the one executor
        (rclpy is initialised by then).
    node_name : str
        For the error line.
    args : list of str, optional
        Command-line arguments for ``rclpy.init``.
    prepare : callable, optional
        Called with what ``make_node`` returned before it spins (e.g. to
        compile a kernel): a signal meanwhile is a clean shutdown of a node
        that exists.

    Returns
    -------
    int
        The exit code: 0, or 1 for an invalid configuration.

    """
    retain_freed_memory()
    interrupts = _Interrupts()
    # Replaces the executables' early handlers (ros/executables.py): from
    # here on a signal is a shutdown of whatever exists.
    signal.signal(signal.SIGINT, interrupts)
    signal.signal(signal.SIGTERM, interrupts)
    code = 0
    nodes = ()
    try:
        rclpy.init(args=args)
        node = make_node()
        nodes = tuple(node) if isinstance(node, tuple) else (node,)
        route_warnings_to(nodes[0].get_logger())
        if prepare is not None:
            prepare(node)
        # A signal during prepare (a first compilation takes seconds) has shut
        # the context down already: then there is nothing to spin.
        if rclpy.ok() and not interrupts.count:
            executor = SingleThreadedExecutor()
            for each in nodes:
                executor.add_node(each)

            def finalized() -> bool:
                return any(getattr(each, 'finalized', False) for each in nodes)
            while rclpy.ok() and not interrupts.count and not finalized():
                executor.spin_once(timeout_sec=0.5)
            if finalized():
                linger(executor, _FINALIZED_LINGER_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        # A configuration mistake: say what is wrong, without a traceback.
        print(f'[{node_name}] error: invalid configuration: {exc}', file=sys.stderr)
        code = 1
    except Exception:   # noqa: B902 - re-raised unless a signal caused it
        # A signal shuts the rcl context down at once: whatever rclpy call ran
        # then (creating a publisher, publishing) fails with an RCLError.
        # That is the shutdown the user asked for, not an error.
        if not interrupts.count and rclpy.ok():
            raise
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for each in reversed(nodes):
            each.destroy_node()
        rclpy.try_shutdown()
    return code
