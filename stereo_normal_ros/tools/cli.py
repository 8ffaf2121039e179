# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Command line of the package: ``python -m stereo_normal_ros COMMAND ...``.

Each command lives in its own module, which exposes ``register(subparsers)``:
it adds its sub-parser(s) and sets ``func`` (called with the parsed
arguments, returning the exit code). A user's mistake (bad file, bad value)
raises ``ValueError`` or ``OSError``, a missing optional package
``MissingDependencyError``; each is printed as one ``error:`` line with
exit code 2, never as a traceback. Ctrl-C ends a command with exit code 130,
SIGTERM (``kill``, ``timeout``) with 143, both quietly and after the
command's own clean-up: the nodes and relays it started are stopped, not
left running on the domain.
"""

import argparse
import contextlib
import importlib
import signal
import sys
import threading

from stereo_normal_ros.tools.dependencies import MissingDependencyError

# Modules that contribute commands, in the order ``--help`` lists them.
COMMAND_MODULES = (
    'stereo_normal_ros.tools.paper',
    'stereo_normal_ros.tools.bench_core',
    'stereo_normal_ros.tools.correction_cli',
    'stereo_normal_ros.tools.demo',
    'stereo_normal_ros.tools.bench_node',
    'stereo_normal_ros.tools.bench_matcher',
    'stereo_normal_ros.tools.sigint_probe',
)


def build_parser():
    """Return the top-level argument parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog='python -m stereo_normal_ros',
        description='Normal-stereo triangulation (solution (18)) and '
                    'principal-point correction for multi-camera rigs.')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is, so that its clean-up runs as for Ctrl-C."""


@contextlib.contextmanager
def _terminate_as_interrupt():
    """Raise :class:`Terminated` on SIGTERM while the command runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum, frame):
        raise Terminated()
    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv=None):
    """Parse ``argv`` and run the chosen command; return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _terminate_as_interrupt():
            return int(args.func(args) or 0)
    except (ValueError, OSError, MissingDependencyError) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except Terminated:
        return 143
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
