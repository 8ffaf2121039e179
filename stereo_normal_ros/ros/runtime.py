# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
How the package's nodes run as processes: signals, memory, warnings, the spin loop.

Both executables (``triangulation_node``, ``stereo_matcher_node``) call
:func:`run_node` from their ``main()``.
"""

from collections.abc import Callable, Mapping, Sequence
import ctypes
import gc
import os
import signal
import sys
import time
from typing import Any
import warnings

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from stereo_normal_ros.ros.launch_args import LAUNCH_PID_VARIABLE

__all__ = ['GIL_SWITCH_INTERVAL_S', 'SPIN_TIMEOUT_S', 'StartUpObjects',
           'hand_over_the_gil_quickly', 'linger', 'retain_freed_memory', 'route_warnings_to',
           'run_node']

_LOG_THROTTLE_S = 5.0


# glibc mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def retain_freed_memory(mmap_threshold: int = 32 * 2 ** 20,
                        trim_threshold: int = 128 * 2 ** 20) -> bool:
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
        # The process's own symbols: the C library it runs on (no ldconfig run).
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold))) and \
        bool(mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))


#: How long a thread holding the GIL runs before one waiting for it gets it, s.
GIL_SWITCH_INTERVAL_S = 0.0005


def hand_over_the_gil_quickly(interval_s: float = GIL_SWITCH_INTERVAL_S) -> None:
    """
    Make a thread waiting for the GIL get it within ``interval_s`` (Python's default: 5 ms).

    The matcher matches in a thread of its own while the executor's thread
    takes the next images, and every return from OpenCV or numba (which
    run without the GIL) waits for the GIL again: with the default interval
    each such wait can last 5 ms when the other thread runs Python (an
    executor round of two nodes, the take of an image), and a frame has
    dozens of them. At 30 Hz on two busy cores the single-process pipeline's
    median latency was lower with 0.5 ms in each of five interleaved pairs
    of runs, by 10-50 % (doc/benchmarks/pipeline.rst).
    Process-wide, so only the nodes' ``main`` calls it (through
    :func:`run_node`).
    """
    sys.setswitchinterval(float(interval_s))


class StartUpObjects:
    """
    Keep the objects of the start-up out of Python's full garbage collections.

    A node process holds some 70,000 objects once rclpy, numpy, OpenCV and
    numba are imported, and 50,000 more once the numba kernels are loaded.
    Python's cyclic collector walks all of them in each full collection,
    which it starts on its own every so often: 40-60 ms during which the
    process holds the GIL and no message is taken, i.e. a frame late by
    two frame periods. :func:`gc.freeze` after a collection moves the
    objects alive then into a generation the collector never walks (their
    reference counts still free them); a full collection then takes well
    under a millisecond. Process-wide, so only :func:`run_node` uses it: once
    the nodes are built (:meth:`freeze`), and once more when their
    background kernel warm-ups are done (:meth:`freeze_when_warmed_up`,
    called at every turn of the run loop; it looks at each node's
    ``kernel_warm_up``; a reconfigured node warms up again). Each freeze
    exempts what is alive at that moment; what is created after the last one
    is collected as usual.
    """

    def __init__(self) -> None:
        self._frozen_after: list[Any] = []

    @staticmethod
    def freeze() -> None:
        """Collect what is garbage now, then exempt the rest from later collections."""
        gc.collect()
        gc.freeze()

    def freeze_when_warmed_up(self, nodes: Sequence[Any]) -> None:
        """Freeze once after each warm-up of the nodes' kernels ends (one per configure)."""
        for node in nodes:
            warm_up = getattr(node, 'kernel_warm_up', None)
            if warm_up is None or warm_up.running \
                    or any(warm_up is done for done in self._frozen_after):
                continue
            self._frozen_after = [w for w in self._frozen_after
                                  if any(getattr(n, 'kernel_warm_up', None) is w for n in nodes)]
            self._frozen_after.append(warm_up)
            self.freeze()


def route_warnings_to(logger: Any) -> None:
    """Send Python warnings (numpy's RuntimeWarning among them) to ``logger``, once each."""
    def show(message, category, filename, lineno, file=None, line=None):
        logger.warn(f'{category.__name__}: {message} ({os.path.basename(filename)}:{lineno})',
                    throttle_duration_sec=_LOG_THROTTLE_S)
    warnings.showwarning = show


class _Interrupts:
    """
    SIGINT and SIGTERM as a request: the run loop shuts down, in order, at its next turn.

    rclpy's own handlers are not installed (``SignalHandlerOptions.NO``):
    they would shut the context down at once, from the signal, while the
    node still publishes and logs (``RCLError: publisher's context is
    invalid``, "Failed to publish log message to rosout"). This handler only
    counts; the loop sees the count within one ``spin_once`` timeout and
    destroys the node before it shuts rclpy down. ``ros2 launch`` forwards a
    terminal's Ctrl-C to the node, which got its own already: a second
    signal is counted and changes nothing.
    """

    def __init__(self):
        self.count = 0
        self.abandon = False

    def __call__(self, signum, frame):
        self.count += 1
        if self.abandon:
            # The node is still being built (a second on a busy machine): end
            # the process at once, as the executables' early handlers do.
            # Nothing runs yet that would need shutting down; an exception
            # raised from here could land anywhere (a __del__ prints it).
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)


#: The run loop's longest wait for work: how late it notices a signal, s.
SPIN_TIMEOUT_S = 0.1
# After a lifecycle shutdown the loop answers this long more: the response
# of ~/change_state is still on its way out.
_FINALIZED_LINGER_S = 1.0


class _Launch:
    """
    The ``ros2 launch`` process that started the node, when a launch file of the package did.

    The launch files give each node the launch's pid in
    :data:`~stereo_normal_ros.ros.launch_args.LAUNCH_PID_VARIABLE`. A Ctrl-C
    that lands while launch spawns the nodes can end launch (its own
    ``KeyboardInterrupt``) and leave a node it had just started outside its
    books, with nobody to stop it. :meth:`gone` tells the run loop that the
    launch has exited: its process no longer exists or, for a node it
    started itself (not through a ``prefix`` such as gdb), the node has a new
    parent (which also tells while the exited launch is not yet reaped).
    Without the variable (``ros2 run``, a shell, the tools) nothing is
    watched.
    """

    def __init__(self, environment: Mapping[str, str] = os.environ) -> None:
        try:
            pid = int(environment.get(LAUNCH_PID_VARIABLE, ''))
        except ValueError:
            pid = 0
        self.pid = pid if pid > 1 else None
        self._child = self.pid is not None and os.getppid() == self.pid
        self._next_look = 0.0
        self.exited = False

    def gone(self) -> bool:
        """Return whether the launch has exited (a system call at most every SPIN_TIMEOUT_S)."""
        if self.pid is None or self.exited:
            return self.exited
        now = time.monotonic()
        if now < self._next_look:
            return False
        self._next_look = now + SPIN_TIMEOUT_S
        if self._child and os.getppid() != self.pid:
            self.exited = True
        else:
            try:
                os.kill(self.pid, 0)
            except ProcessLookupError:
                self.exited = True
            except OSError:     # PermissionError: it exists
                pass
        return self.exited


def linger(executor: Executor, seconds: float) -> None:
    """Spin ``executor`` for ``seconds`` more (rclpy's answers on their way out)."""
    deadline = time.monotonic() + seconds
    while rclpy.ok() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=max(0.0, deadline - time.monotonic()))


def run_node(make_node: Callable[[], Any], node_name: str, *, args: Sequence[str] | None = None,
             prepare: Callable[[Any], object] | None = None) -> int:
    """
    Run a node until shutdown: the ``main()`` of the package's executables.

    Process-wide first: :func:`retain_freed_memory` and
    :func:`hand_over_the_gil_quickly`. Then ``rclpy.init``, ``make_node()``,
    ``prepare``, the start-up's objects frozen out of garbage collections
    (:class:`StartUpObjects`, again once the kernels are warm), spin until a signal or the node's
    lifecycle ``shutdown`` (``node.finalized``), then destroy and shut down. SIGINT
    and SIGTERM never raise KeyboardInterrupt: they end the loop within
    :data:`SPIN_TIMEOUT_S`, and the node is destroyed while its context is
    still valid (see :class:`_Interrupts`); one while rclpy initialises or
    the node is built ends the process at once with exit code 0. Under a
    launch file of the package the loop also ends when the ``ros2 launch``
    process has exited (see :class:`_Launch`). A
    ``ValueError`` from ``make_node`` is a configuration mistake: one line
    on stderr and exit code 1.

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
        start compiling a kernel in the background); it must return at once.

    Returns
    -------
    int
        The exit code: 0, or 1 for an invalid configuration.

    """
    retain_freed_memory()
    hand_over_the_gil_quickly()
    interrupts = _Interrupts()
    launch = _Launch()
    # Replaces the executables' early handlers (ros/executables.py): from
    # here on a signal is a shutdown of whatever exists.
    signal.signal(signal.SIGINT, interrupts)
    signal.signal(signal.SIGTERM, interrupts)
    code = 0
    nodes: tuple[Any, ...] = ()
    try:
        interrupts.abandon = True
        rclpy.init(args=None if args is None else list(args),
                   signal_handler_options=SignalHandlerOptions.NO)
        node = make_node()
        nodes = tuple(node) if isinstance(node, tuple) else (node,)
        interrupts.abandon = False
        route_warnings_to(nodes[0].get_logger())
        if prepare is not None and not interrupts.count:
            prepare(node)
        start_up = StartUpObjects()
        start_up.freeze()
        if rclpy.ok() and not interrupts.count:
            executor = SingleThreadedExecutor()
            for each in nodes:
                executor.add_node(each)

            def finalized():
                return any(getattr(each, 'finalized', False) for each in nodes)
            while rclpy.ok() and not interrupts.count and not finalized() and not launch.gone():
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                start_up.freeze_when_warmed_up(nodes)
            if finalized():
                linger(executor, _FINALIZED_LINGER_S)
            elif launch.exited:
                nodes[0].get_logger().warn(
                    f'the ros2 launch process (pid {launch.pid}) has exited: shutting down')
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        # A configuration mistake: say what is wrong, without a traceback.
        print(f'[{node_name}] error: invalid configuration: {exc}', file=sys.stderr)
        code = 1
    except Exception:   # noqa: B902 - re-raised unless a signal caused it
        # After a signal the process is going down: an rclpy call that fails
        # then is part of the shutdown the user asked for, not an error.
        if not interrupts.count and rclpy.ok():
            raise
    finally:
        interrupts.abandon = False
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for each in reversed(nodes):
            each.destroy_node()
        rclpy.try_shutdown()
    return code
