# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The demo: ``python -m stereo_normal_ros demo [--output DIR] [--frames N] ...``.

Runs the triangulation node on the shipped default rig (a subprocess, real
rclpy over localhost DDS) against a synthetic rover scene
(:mod:`stereo_normal_ros.tools.scene`): publishes camera info for every camera,
waits until the node reports ``rig_ready``, publishes frames of noisy
keypoint pairs with a few wrong matches, and checks each frame's ``points``
against the truth. Then it publishes reference marks seen by all three
cameras (the top camera's true principal point being off from its camera
info) and calls the node's ``correct_principal_points`` service once.
With every frame it also publishes the same features tracked over all three
cameras (:mod:`stereo_normal_ros.tools.demo_tracks`): the node's drift
monitor has to find the top camera's offset from them before any mark is
used, and after the correction three views are compared with the pair.
This module holds the command and the node subprocess; what is said over
rclpy is :mod:`stereo_normal_ros.tools.demo_session`, the plot
:mod:`stereo_normal_ros.tools.demo_plot`.

It writes into the output folder a rosbag2 bag (mcap) of every input and
output as recorded over DDS, a PNG plot (top and side view, truth and
result) and the node's log, prints a summary and exits 0 when every check
passes, 1 when one fails (saying which) or the node misbehaves. Every step
waits for what it needs (the node in the graph, its rig, its answers), as
long as that takes, up to one deadline for the whole run: ``--timeout S``
(default :data:`DEFAULT_TIMEOUT_S`). A step still waiting then fails the
demo, saying which step and what it waited for. The node subprocess is
always stopped (SIGINT, then killed if it has not exited within
:data:`NODE_STOP_TIMEOUT_S`).

Every rclpy process it starts stays on this machine, in a graph of its own:
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a free ``ROS_DOMAIN_ID``
chosen by :func:`~stereo_normal_ros.tools.ros_env.configure_ros_environment`
(never the one the shell exported) are set before rclpy is imported, and
said in the first line. The node runs under a name of this run's own
(``stereo_normal_triangulation_demo_<pid>_<random>``, with the shipped
parameters written for that name into the output folder); the demo fails,
before it publishes a frame and again before it calls the correction
service, if the graph holds any node it did not start, and it only calls
the service of its own node.
"""

import argparse
import os
import pathlib
import secrets
import shutil
import subprocess
import sys
import time
from typing import Any, Union

import numpy as np

from stereo_normal_ros.tools.arguments import positive_float, positive_int
from stereo_normal_ros.tools.demo_plot import plot
from stereo_normal_ros.tools.demo_report import DemoError
from stereo_normal_ros.tools.demo_session import DemoSession
from stereo_normal_ros.tools.dependencies import require
from stereo_normal_ros.tools.ros_env import (
    configure_ros_environment, default_config_file, domain_note, node_command, start_logged,
    stop_process)
from stereo_normal_ros.tools.scene import load_node_parameters, NODE_NAME, RoverScene
import yaml

DEFAULT_OUTPUT = 'demo_output'
BAG_NAME = 'demo_bag'
PLOT_NAME = 'demo.png'
LOG_NAME = 'node.log'
PARAMS_NAME = 'node_params.yaml'

#: Every wait of the demo ends by this many seconds after its start (``--timeout``).
DEFAULT_TIMEOUT_S = 120.0
#: A node that has not exited this long after SIGINT is killed (a hang guard).
NODE_STOP_TIMEOUT_S = 30.0


def register(subparsers: Any) -> None:
    """Add the ``demo`` command to a sub-parser collection."""
    parser = subparsers.add_parser(
        'demo', help='run the node on a synthetic rover scene and check it',
        description='Start the triangulation node on the default rig, feed it a synthetic '
                    'rover scene over localhost DDS, check points and the principal-point '
                    'correction against the truth, and write a bag and a plot.')
    parser.add_argument('--output', type=pathlib.Path, default=pathlib.Path(DEFAULT_OUTPUT),
                        help=f'output folder (default: ./{DEFAULT_OUTPUT})')
    parser.add_argument('--frames', type=positive_int, default=10,
                        help='frames of keypoint pairs (default: 10)')
    parser.add_argument('--pairs', type=positive_int, default=2000,
                        help='keypoint pairs per frame (default: 2000)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--timeout', type=positive_float, default=DEFAULT_TIMEOUT_S,
                        metavar='S',
                        help='seconds from the start by which every step must have got what '
                             'it waits for (the node up, its answers), else the demo fails '
                             f'naming that step (default: {DEFAULT_TIMEOUT_S:g})')
    parser.add_argument('--real', action='store_true',
                        help='instead: the matcher and the triangulation node on a real '
                             'stereo pair with ground truth (Middlebury 2014 Motorcycle)')
    parser.set_defaults(func=_run_chosen)


def _run_chosen(args: argparse.Namespace) -> int:
    if args.real:
        from stereo_normal_ros.tools.demo_real import run as run_real
        return run_real(args)
    return run(args)


def _prepare_output(output: pathlib.Path) -> pathlib.Path:
    """Create the output folder; remove a previous demo bag in it."""
    output.mkdir(parents=True, exist_ok=True)
    bag = output / BAG_NAME
    if bag.exists():
        if not (bag / 'metadata.yaml').is_file():
            raise FileExistsError(f'{bag} exists and is not a rosbag2 bag; choose another '
                                  '--output or remove it')
        shutil.rmtree(bag)
    return bag


def run(args: argparse.Namespace) -> int:
    """Run the demo with parsed arguments; return the exit code."""
    start = time.monotonic()
    require('rosbags', 'matplotlib', what='the demo')
    configure_ros_environment()
    config = default_config_file()
    output = args.output
    bag_path = _prepare_output(output)
    print(f'demo: {args.frames} frames of {args.pairs} pairs, seed {args.seed}, '
          f'{domain_note()}', flush=True)
    # A name of this run's own: the service the demo calls can only be its node's.
    node_name = f'{NODE_NAME}_demo_{os.getpid()}_{secrets.token_hex(3)}'
    params_path = _write_node_parameters(config, node_name, output / PARAMS_NAME)
    print(f'demo: node parameters {config}, as node /{node_name} ({params_path})',
          flush=True)
    scene = RoverScene.from_config_file(config, np.random.default_rng(args.seed))
    log_path = output / LOG_NAME
    node_process = _start_node(params_path, log_path, node_name)
    session = None
    try:
        session = DemoSession(scene, args, bag_path, node_process, log_path, start=start,
                              timeout_s=args.timeout, node_name=node_name)
        failures = session.run()
    except DemoError as exc:
        print(f'demo FAILED: {exc}', file=sys.stderr, flush=True)
        print(f'summary: FAILED after {time.monotonic() - start:.1f} s: {_first_line(exc)}',
              flush=True)
        return 1
    finally:
        try:
            if session is not None:
                session.close()
        finally:
            stopped = stop_process(node_process, NODE_STOP_TIMEOUT_S)
    if stopped:
        failures.append(f'the node {stopped} (see {log_path})')
    plot(session, output / PLOT_NAME)
    print(f'demo: wrote {bag_path}, {output / PLOT_NAME} and {log_path}', flush=True)
    elapsed = time.monotonic() - start
    if failures:
        for failure in failures:
            print(f'demo FAILED: {failure}', file=sys.stderr, flush=True)
        print(f'summary: FAILED {len(failures)} check(s) in {elapsed:.1f} s: '
              f'{_first_line(failures[0])}', flush=True)
        return 1
    print(f'summary: PASSED in {elapsed:.1f} s: {session.summary_text()}', flush=True)
    return 0


def _first_line(text: object) -> str:
    return str(text).splitlines()[0] if str(text) else ''


# --------------------------------------------------------------------------
# The node subprocess
# --------------------------------------------------------------------------

def _write_node_parameters(config: Union[str, pathlib.Path], node_name: str,
                           path: pathlib.Path) -> pathlib.Path:
    """Write `config`'s node parameters for a node called `node_name`; return `path`."""
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(f'# {config}, for the node of one demo run\n')
        yaml.safe_dump({node_name: {'ros__parameters': load_node_parameters(config)}}, stream,
                       sort_keys=False, default_flow_style=None)
    return path


def _start_node(params_path: pathlib.Path, log_path: pathlib.Path,
                node_name: str) -> subprocess.Popen:
    """Start the node as `node_name` on `params_path`, its output going to `log_path`."""
    return start_logged([*node_command('triangulation_node'), '--ros-args',
                         '-r', f'__node:={node_name}', '--params-file', str(params_path)],
                        log_path)
