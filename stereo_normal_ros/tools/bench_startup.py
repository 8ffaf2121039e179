# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The node's start-up, cold and warm (``bench-node --startup``).

The triangulation node is started as its console script with
``NUMBA_CACHE_DIR`` pointing at a fresh directory: the cold run finds the
cache empty (as after a fresh install), the warm run that follows finds what
the cold one compiled. From the moment its ``keypoint_pairs`` subscription
matches, keypoint clouds go to it at 20 Hz (reliable, depth 10,
:class:`stereo_normal_ros.tools.node_traffic.Traffic`); each run lasts until
the node's log says the compiled kernels serve, plus ``--settle`` seconds.
Reported per run: the seconds from the match to the first answer, the
clouds sent and lost (sent after the match, never answered), and when
(seconds after the warm-up began, from the node's log) numba took over.
"""

import pathlib
import re
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional

from stereo_normal_ros.tools.bench_client import BenchError
from stereo_normal_ros.tools.node_traffic import NodeProcess, Traffic
from stereo_normal_ros.tools.ros_env import stop_process, wait_for_participant

__all__ = ['DEFAULT_SETTLE_S', 'format_startup', 'startup']

#: Seconds the stream goes on after numba took over.
DEFAULT_SETTLE_S = 2.0
_MATCH_TIMEOUT_S = 60.0
_SWITCH_TIMEOUT_S = 120.0
_ANSWER_WAIT_S = 3.0
_SWITCHED = re.compile(r'kernels: switched from numpy to numba after ([0-9.]+) s')


def _one_run(label: str, cache_dir: str, log_dir: str, settle_s: float) -> Dict[str, Any]:
    log_path = pathlib.Path(log_dir) / f'{label}.log'
    node = NodeProcess('triangulation', f'/startup_{label}', log_path,
                       {'NUMBA_CACHE_DIR': cache_dir})
    traffic = None
    try:
        # Our participant after the node's (see wait_for_participant); the
        # match is timed from then on, as before.
        wait_for_participant(node.process, _MATCH_TIMEOUT_S)
        traffic = Traffic('triangulation', f'/startup_{label}')
        end = time.monotonic() + _MATCH_TIMEOUT_S
        while traffic.matched_at is None:
            if node.process.poll() is not None or time.monotonic() > end:
                raise BenchError(f'the node did not subscribe within {_MATCH_TIMEOUT_S:g} s '
                                 f'({label}):\n{node.output()[-2000:]}')
            time.sleep(0.02)
        end = time.monotonic() + _SWITCH_TIMEOUT_S
        switched = None
        while switched is None:
            if node.process.poll() is not None or time.monotonic() > end:
                raise BenchError(f'the node never switched to numba ({label}):\n'
                                 f'{node.output()[-2000:]}')
            found = _SWITCHED.search(node.output())
            switched = float(found.group(1)) if found else None
            time.sleep(0.05)
        time.sleep(settle_s)
        traffic.stop_inputs()
        end = time.monotonic() + _ANSWER_WAIT_S
        while traffic.lost() and time.monotonic() < end:
            time.sleep(0.02)
        result = {'run': label, 'first_answer_s': traffic.first_answer_s(),
                  'sent': len(traffic.sent), 'lost': traffic.lost(),
                  'numba_after_s': switched,
                  'compiled': 'compiled in' in node.output()}
    finally:
        if traffic is not None:
            traffic.close()
        problem = stop_process(node.process, 5.0)
        node.kill()
    if problem:
        raise BenchError(f'the node {problem} ({label}):\n{node.output()[-2000:]}')
    return result


def startup(*, settle_s: float = DEFAULT_SETTLE_S,
            log: Optional[Callable[[str], None]] = None) -> List[Dict[str, Any]]:
    """
    Start the node cold (empty numba cache), then warm (the cache the cold run filled).

    Returns
    -------
    list of dict
        Per run: ``run`` ('cold', 'warm'), ``first_answer_s`` (match to
        first answer; None: no answer), ``sent``, ``lost``,
        ``numba_after_s`` (warm-up start to numba serving) and ``compiled``
        (whether the node compiled anything).

    Raises
    ------
    BenchError
        If the node does not start, switch or stop cleanly.

    """
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_startup_') as work:
        cache = str(pathlib.Path(work) / 'numba_cache')
        for label in ('cold', 'warm'):
            row = _one_run(label, cache, work, settle_s)
            if log is not None:
                log(format_startup([row]).splitlines()[-1])
            rows.append(row)
    return rows


def format_startup(rows: List[Dict[str, Any]]) -> str:
    """Return the rows as a table (a header line, then one line per run)."""
    lines = ['run   first answer after match   clouds sent   lost   numba serves after']
    for row in rows:
        first = row['first_answer_s']
        first_text = 'none' if first is None else f'{first:.3f} s'
        lines.append(f'{row["run"]:<5} {first_text:>26} {row["sent"]:>13} {row["lost"]:>6} '
                     f'{row["numba_after_s"]:>18.2f} s')
    return '\n'.join(lines)
