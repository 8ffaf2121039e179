# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The machine a benchmark ran on, for its first output line and its JSON.

CPU model (``/proc/cpuinfo``), the cores this process may use, the load
average (1, 5 and 15 minutes: other work on a shared machine) and the local
date and time. :func:`machine_facts` returns them as a dict,
:func:`machine_line` as one line of text.
"""

import datetime
import os
import pathlib
import platform
import typing

_CPUINFO = pathlib.Path('/proc/cpuinfo')
# The field that names the CPU model: x86, then ARM and others.
_MODEL_FIELDS = ('model name', 'Model', 'Hardware', 'cpu model', 'Processor')


def cpu_model(cpuinfo: typing.Optional[str] = None) -> str:
    """
    Return the CPU model named in ``/proc/cpuinfo``.

    Parameters
    ----------
    cpuinfo : str, optional
        The text of ``/proc/cpuinfo`` (default: read it).

    Returns
    -------
    str
        The first model field found, else ``platform.processor()`` or
        ``platform.machine()`` (e.g. where there is no ``/proc``).

    """
    if cpuinfo is None:
        try:
            cpuinfo = _CPUINFO.read_text(encoding='utf-8', errors='replace')
        except OSError:
            cpuinfo = ''
    fields: typing.Dict[str, str] = {}
    for line in cpuinfo.splitlines():
        name, colon, value = line.partition(':')
        if colon and value.strip():
            fields.setdefault(name.strip(), value.strip())
    for name in _MODEL_FIELDS:
        if name in fields:
            return fields[name]
    return platform.processor() or platform.machine() or 'unknown CPU'


def usable_cores() -> int:
    """Return the number of cores this process may run on."""
    if hasattr(os, 'sched_getaffinity'):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine_facts() -> dict:
    """
    Return the machine facts of a benchmark run, as JSON-ready values.

    Returns
    -------
    dict
        ``cpu_model`` (str), ``cores`` (int, usable by this process),
        ``load_average`` (list of 3 float: 1, 5 and 15 minutes; None where
        the system has none) and ``date`` (ISO 8601, local time with its
        UTC offset, seconds).

    """
    try:
        load = [round(value, 2) for value in os.getloadavg()]
    except (AttributeError, OSError):
        load = None
    return {
        'cpu_model': cpu_model(),
        'cores': usable_cores(),
        'load_average': load,
        'date': datetime.datetime.now().astimezone().isoformat(timespec='seconds'),
    }


def machine_line(facts: typing.Optional[dict] = None) -> str:
    """
    Return the machine facts as one line of text.

    ``'AMD EPYC, 2 cores, load average 1.44 0.73 0.31, 2026-01-02T03:04:05+00:00'``

    Parameters
    ----------
    facts : dict, optional
        As returned by :func:`machine_facts` (default: measured now).

    Returns
    -------
    str

    """
    f = machine_facts() if facts is None else facts
    load = 'n/a' if f['load_average'] is None else ' '.join(
        f'{value:.2f}' for value in f['load_average'])
    cores = f'{f["cores"]} core{"s" if f["cores"] != 1 else ""}'
    return f'{f["cpu_model"]}, {cores}, load average {load}, {f["date"]}'
