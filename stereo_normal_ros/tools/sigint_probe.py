# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Ctrl-C at random instants of a node's first seconds (``sigint-probe``).

``python -m stereo_normal_ros sigint-probe --node triangulation|matcher [--runs N]
[--within S] [--parallel P] [--seed K] [--json]``

Each run starts the node as its console script (in a namespace of its own,
with a fresh numba cache so that the kernels compile, as after a fresh
install) with traffic flowing from its subscription on
(:class:`stereo_normal_ros.tools.node_traffic.Traffic`), and at an instant
drawn uniformly from ``[0, --within]`` seconds after the start sends, in
turn: one SIGINT, two SIGINTs 50 ms apart, one SIGTERM. A run is unclean
when the node exits with a code other than 0, more than 1 s after the
(first) signal, or writes a traceback, an ``RCLError``, "Failed to publish
log message", "failed to initialize wait set" or an ``internal_error``
count. A signal that lands before the interpreter has run the package's
first instruction (Python's own start-up: the executables' handlers are not
installed yet, told by the process's caught and ignored signal masks in
``/proc``) is out of the package's reach: those runs are counted apart.
The exit code is 1 when a run after the first instruction was unclean.
"""

import json
import pathlib
import random
import signal
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Dict, List, Optional

from stereo_normal_ros.tools.arguments import positive_int
from stereo_normal_ros.tools.machine import machine_line
from stereo_normal_ros.tools.node_traffic import NodeProcess, NODES, Traffic
from stereo_normal_ros.tools.ros_env import configure_ros_environment, domain_note

__all__ = ['PATTERNS', 'VARIANTS', 'probe', 'register', 'summary']

#: The signal variants, in the order runs take them.
VARIANTS = ('sigint', 'sigint_twice', 'sigterm')
#: What a clean exit never writes.
PATTERNS = ('Traceback', 'RCLError', 'Failed to publish log message',
            'failed to initialize wait set', 'internal_error', 'KeyboardInterrupt')
#: The longest a clean exit takes after the signal, seconds.
EXIT_LIMIT_S = 1.0
_SECOND_SIGNAL_S = 0.05
_EXIT_WAIT_S = 10.0


def _our_handlers_installed(pid: int) -> Optional[bool]:
    """Return whether the package handles (or ignores) SIGTERM yet: its first instruction ran."""
    bit = 1 << (signal.SIGTERM - 1)
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as status:
            masks = {k: int(v, 16) for k, v in
                     (line.split(':\t') for line in status if line.startswith(('SigCgt',
                                                                               'SigIgn')))}
    except (OSError, ValueError):
        return None
    return bool((masks.get('SigCgt', 0) | masks.get('SigIgn', 0)) & bit)


def _one_run(node: str, index: int, variant: str, instant_s: float, work: str,
             ) -> Dict[str, Any]:
    namespace = f'/sigint_probe_{index}'
    traffic = Traffic(node, namespace)
    cache = pathlib.Path(work) / f'cache_{index}'
    process = NodeProcess(node, namespace, pathlib.Path(work) / f'run_{index}.log',
                          {'NUMBA_CACHE_DIR': str(cache)})
    try:
        delay = process.started + instant_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        pid = process.process.pid
        alive_before = process.process.poll() is None
        ours = _our_handlers_installed(pid) if alive_before else None
        sent_at = time.monotonic()
        first = signal.SIGTERM if variant == 'sigterm' else signal.SIGINT
        if alive_before:
            process.process.send_signal(first)
            if variant == 'sigint_twice':
                time.sleep(_SECOND_SIGNAL_S)
                if process.process.poll() is None:
                    process.process.send_signal(signal.SIGINT)
        try:
            code = process.process.wait(timeout=_EXIT_WAIT_S)
        except Exception:   # noqa: B902 - subprocess.TimeoutExpired: killed below
            code = None
        exit_s = time.monotonic() - sent_at
    finally:
        process.kill()
        traffic.close()
    output = process.output()
    problems = []
    if not alive_before:
        problems.append(f'had exited before the signal (code {process.process.returncode})')
    if code is None:
        problems.append(f'still running {_EXIT_WAIT_S:g} s after the signal')
    elif code != 0:
        problems.append(f'exit code {code}')
    if code is not None and exit_s > EXIT_LIMIT_S:
        problems.append(f'exit {exit_s:.2f} s after the signal')
    problems += [f'wrote {pattern!r}' for pattern in PATTERNS if pattern in output]
    return {'run': index, 'node': node, 'variant': variant, 'instant_s': round(instant_s, 3),
            'first_instruction_ran': ours, 'exit_code': code, 'exit_s': round(exit_s, 3),
            'answers': len(traffic.answers), 'problems': problems,
            'output': output if problems else ''}


def probe(node: str, runs: int, *, within_s: float = 5.0, parallel: int = 2, seed: int = 0,
          log: Optional[Callable[[str], None]] = None) -> List[Dict[str, Any]]:
    """
    Run ``runs`` signal probes of ``node``, ``parallel`` at a time.

    Returns
    -------
    list of dict
        Per run: ``variant``, ``instant_s``, ``first_instruction_ran``
        (False: the signal came during Python's own start-up), ``exit_code``,
        ``exit_s``, ``answers``, ``problems`` (empty when
        clean) and the node's ``output`` when unclean.

    """
    if node not in NODES:
        raise ValueError(f'--node must be one of {sorted(NODES)}, got {node!r}')
    rng = random.Random(seed)
    plan = [(index, VARIANTS[index % len(VARIANTS)], rng.uniform(0.0, within_s))
            for index in range(runs)]
    results: List[Dict[str, Any]] = []
    lock = threading.Lock()
    with tempfile.TemporaryDirectory(prefix='sigint_probe_') as work:
        for start in range(0, runs, parallel):
            batch = plan[start:start + parallel]
            threads = []

            def run(index, variant, instant):
                result = _one_run(node, index, variant, instant, work)
                with lock:
                    results.append(result)
                if log is not None:
                    log(_run_line(result))
            for item in batch:
                thread = threading.Thread(target=run, args=item)
                thread.start()
                threads.append(thread)
            for thread in threads:
                thread.join()
    return sorted(results, key=lambda r: r['run'])


def _run_line(result: Dict[str, Any]) -> str:
    where = {True: 'ours', False: 'before first instruction', None: 'exited'}[
        result['first_instruction_ran']]
    verdict = '; '.join(result['problems']) or 'clean'
    return (f'run {result["run"]:3d} {result["variant"]:<12} at {result["instant_s"]:5.2f} s '
            f'({where}): exit {result["exit_code"]} after {result["exit_s"]:.3f} s, '
            f'{result["answers"]} answers: {verdict}')


def summary(results: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Return the counts: runs, before the first instruction, unclean (ours and before)."""
    early = [r for r in results if r['first_instruction_ran'] is False]
    ours = [r for r in results if r['first_instruction_ran'] is not False]
    return {'runs': len(results), 'before_first_instruction': len(early),
            'unclean_before_first_instruction': sum(1 for r in early if r['problems']),
            'unclean': sum(1 for r in ours if r['problems']),
            'slowest_exit_s': max((r['exit_s'] for r in ours), default=0.0)}


def register(subparsers: Any) -> None:
    """Add the ``sigint-probe`` command."""
    parser = subparsers.add_parser(
        'sigint-probe', help='Ctrl-C a node at random instants of its first seconds',
        description='Start a node with traffic, send SIGINT (once, twice 50 ms apart) or '
                    'SIGTERM at a random instant of its first seconds, and report every '
                    'exit that is not clean (code, time, traceback, RCLError, rosout).')
    parser.add_argument('--node', choices=sorted(NODES), required=True)
    parser.add_argument('--runs', type=positive_int, default=100)
    parser.add_argument('--within', type=float, default=5.0, metavar='S',
                        help='signal instants are uniform in [0, S] s after the start '
                        '(default: 5)')
    parser.add_argument('--parallel', type=positive_int, default=2,
                        help='runs at a time (default: 2)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', action='store_true', help='print every run as JSON')
    parser.set_defaults(func=_run_command)


def _run_command(args: Any) -> int:
    configure_ros_environment()
    print(f'sigint-probe: {domain_note()}; {machine_line()}',
          file=sys.stderr if args.json else sys.stdout, flush=True)
    results = probe(args.node, args.runs, within_s=args.within, parallel=args.parallel,
                    seed=args.seed, log=None if args.json else print)
    counts = summary(results)
    if args.json:
        print(json.dumps({'summary': counts, 'runs': results}, indent=1))
    else:
        for result in results:
            if result['problems'] and result['first_instruction_ran'] is not False:
                print(f'--- run {result["run"]} output:\n{result["output"]}')
        print(f'{args.node}: {counts["runs"]} runs, {counts["unclean"]} unclean after the '
              f'first instruction (slowest exit {counts["slowest_exit_s"]:.3f} s); '
              f'{counts["before_first_instruction"]} signals before the first instruction '
              f'({counts["unclean_before_first_instruction"]} of them unclean)', flush=True)
    return 1 if counts['unclean'] else 0
