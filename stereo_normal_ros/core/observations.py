# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The reference-observation file: the principal-point correction's input format.

A YAML document::

    units: mm            # free text, echoed in the report
    model: plate         # or digital
    cameras:             # name -> principal point (and anchor, digital)
      cam1: {principal_point: [X0, Y0]}
      cam2: {principal_point: [X0, Y0], anchor: [ax, ay]}
    marks:
      - id: 1
        reference: [X, Y]                    # optional
        observations: {cam1: [x, y], cam2: [x, y]}
    truth: ...           # optional, written by simulate-correction, ignored

Every mistake raises ``ValueError`` naming the file and the problem, in one
line; a file that cannot be opened raises ``OSError``. Nothing in a file
raises anything else (no ``RecursionError``, ``OverflowError`` or
``MemoryError``), whatever it holds.

What a file may cost is bounded; the bounds are checked while it is read,
and reading stops at the first one exceeded:

- at most :data:`MAX_FILE_BYTES` bytes (64 MiB), UTF-8, one YAML document,
  a regular file (a FIFO or a device is refused without blocking);
- at most :data:`MAX_DEPTH` nested collections (16; the format needs 5);
- at most :data:`MAX_NODES` YAML nodes (scalars and collections, 10
  million; a mark of ``n`` cameras is ``9 + 4 n`` nodes);
- at most :data:`MAX_NUMBER_CHARS` characters in a number (100) and a
  magnitude of at most :data:`MAX_ABS_VALUE` (1e12) for every coordinate;
- at most :data:`MAX_MARKS` marks (200,000) and :data:`MAX_CAMERAS`
  cameras (32), so the arrays stay below 100 MiB;
- no tags beyond YAML's standard scalars, sequences and mappings, no
  duplicate keys; an alias (``*name``) is the anchored object itself, shared
  (as ``yaml.safe_dump`` writes shared lists), so it costs one node however
  often it is repeated.

Reading is linear in the file size, in time and in memory: the YAML is read
by :mod:`stereo_normal_ros.core.bounded_yaml` (libyaml's parser where PyYAML
has it, as Debian's and Ubuntu's ``python3-yaml`` do; one loop, no
recursion, no node graph) and the marks are validated in one pass that
fills the arrays at once. Measured on a 2-core x86_64 VM under a load of 4
(Python 3.11, PyYAML 6.0.4 on libyaml 0.2.6), whole-process peak RSS: a valid
50 MB file of 150,000 four-camera marks 7.3-9.0 s, 388 MiB (the former
code, PyYAML's pure-Python ``yaml.safe_load`` and per-mark assignments: 283 s,
3.4 GiB); 5 MB 0.7-1.0 s, 98 MiB
(19 s, 423 MiB). The worst a file within the bounds can do is about 2 us and
80 bytes per node: 10 million empty mappings (40 MB) 21 s, 831 MiB; 10
million floats 18 s, 531 MiB. :func:`read_observations` reports its
progress to an optional callback.
"""

from dataclasses import dataclass
import errno
import math
import numbers
import os
import stat
from typing import Callable, Dict, Optional, Union

import numpy as np
from stereo_normal_ros.core.bounded_yaml import load_yaml, short_repr, YAML_PARSER
from stereo_normal_ros.core.concurrency import MODELS

__all__ = ['MAX_ABS_VALUE', 'MAX_CAMERAS', 'MAX_DEPTH', 'MAX_FILE_BYTES', 'MAX_MARKS',
           'MAX_NODES', 'MAX_NUMBER_CHARS', 'ObservationSet', 'YAML_PARSER',
           'parse_observation_text', 'parse_observations', 'read_observations']

#: Largest observation file read, bytes.
MAX_FILE_BYTES = 64 * 1024 * 1024
#: Deepest nesting of YAML collections (the document's mapping is level 1).
MAX_DEPTH = 16
#: Most YAML nodes (scalars, sequences and mappings) in a file.
MAX_NODES = 10_000_000
#: Longest number (an integer or a float as written), characters.
MAX_NUMBER_CHARS = 100
#: Largest magnitude of a principal point, anchor, reference or observation.
MAX_ABS_VALUE = 1e12
#: Most marks in a file.
MAX_MARKS = 200_000
#: Most cameras in a file.
MAX_CAMERAS = 32

_TOP_KEYS = ('units', 'model', 'cameras', 'marks', 'truth')
_CAMERA_KEYS = ('principal_point', 'anchor')
_MARK_KEYS = ('id', 'reference', 'observations')
_MARK_KEY_SET = frozenset(_MARK_KEYS)
_short = short_repr


@dataclass(frozen=True)
class ObservationSet:
    """
    A validated observation file, as arrays.

    Attributes
    ----------
    source : str
        The file name (for messages).
    units : str or None
    model : str or None
        As given in the file.
    camera_names : tuple of str, length n
    principal_points : numpy.ndarray, shape (n, 2)
    anchors : numpy.ndarray, shape (n, 2), or None
        None unless every camera has an anchor.
    cameras_without_anchor : tuple of str
    mark_ids : tuple, length M
    observations : numpy.ndarray, shape (M, n, 2)
        NaN where a camera did not see a mark.
    references : numpy.ndarray, shape (M, 2), or None
        None when no mark has a reference; NaN rows for marks without one.

    """

    source: str
    units: object
    model: object
    camera_names: tuple
    principal_points: np.ndarray
    anchors: object
    cameras_without_anchor: tuple
    mark_ids: tuple
    observations: np.ndarray
    references: object


def _load_yaml(text, source, progress):
    """Return the one YAML document of `text` as Python objects, within the bounds."""
    return load_yaml(text, source, max_depth=MAX_DEPTH, max_nodes=MAX_NODES,
                     max_number_chars=MAX_NUMBER_CHARS, progress=progress)


# --------------------------------------------------------------------------
# Python objects -> ObservationSet
# --------------------------------------------------------------------------

def _is_number(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _float(value, where, source):
    """Return a number within the bounds as a float, else raise ValueError."""
    try:
        number = float(value)
    except (OverflowError, ValueError, TypeError):
        number = None
    if number is not None and not math.isfinite(number):
        raise ValueError(f'{source}: {where} contains a non-finite number: {_short(value)}')
    if number is None or abs(number) > MAX_ABS_VALUE:
        raise ValueError(f'{source}: {where} contains {_short(value)}, beyond the largest '
                         f'magnitude {MAX_ABS_VALUE:g}')
    return number


def _pair(value, where, source):
    """Return a finite 2-vector from a YAML value, else raise ValueError."""
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(
            _is_number(v) for v in value):
        raise ValueError(f'{source}: {where} must be a pair of numbers [x, y], got '
                         f'{_short(value)}')
    return [_float(v, where, source) for v in value]


def _mapping(value, where, source):
    if not isinstance(value, dict):
        kind = type(value).__name__ if value is not None else 'nothing'
        raise ValueError(f'{source}: {where} must be a mapping, got {kind}')
    return value


def _listing(values, most=8):
    values = [str(_short(v)) if not isinstance(v, str) else _short(v)[1:-1] for v in values]
    more = f' and {len(values) - most} more' if len(values) > most else ''
    return ', '.join(values[:most]) + more


def _unknown_keys(mapping, allowed, where, source):
    unknown = [k for k in mapping if k not in allowed]
    if unknown:
        raise ValueError(f'{source}: {where} has unknown key(s) {_listing(unknown)} '
                         f'(allowed: {", ".join(allowed)})')


def _check_id(mark_id, where, source):
    if not isinstance(mark_id, (str, numbers.Integral)) or isinstance(mark_id, bool):
        raise ValueError(f'{source}: {where} id must be an integer or text, '
                         f'got {_short(mark_id)}')


def _check_mark(mark, m, source):
    """Raise ValueError if `mark` (marks[m]) is not a mapping with an id and known keys."""
    where = f'marks[{m}]'
    mark = _mapping(mark, where, source)
    _unknown_keys(mark, _MARK_KEYS, where, source)
    if 'id' not in mark:
        raise ValueError(f'{source}: {where} has no id')


def _is_pair(value):
    """Return whether `value` is a list of two floats or ints (the common, fast case)."""
    if type(value) is not list or len(value) != 2:
        return False
    x, y = value
    return (type(x) is float or type(x) is int) and (type(y) is float or type(y) is int)


def _as_array(values, where, source):
    """
    Return flat Python numbers as a (K, 2) float array, or raise ValueError.

    ``where(k)`` names the pair of ``values[2 k]`` for the message.
    """
    try:
        array = np.array(values, dtype=np.float64).reshape(-1, 2)
    except OverflowError:
        array = None
    if array is None or not np.all(np.abs(array) <= MAX_ABS_VALUE):
        # Find the first bad one for the message (NaN fails the comparison too).
        for k, value in enumerate(values):
            _float(value, where(k // 2), source)
    return array


def parse_observations(document: object, source: str = '<document>') -> ObservationSet:
    """
    Validate a parsed observation document and return it as arrays.

    Parameters
    ----------
    document : object
        The YAML document (a mapping, see the module docstring).
    source : str
        Name used in error messages.

    Returns
    -------
    ObservationSet

    Raises
    ------
    ValueError
        Naming ``source`` and the problem: wrong structure, unknown keys, a
        non-numeric, non-finite or too large number, no cameras or marks,
        more than :data:`MAX_CAMERAS` cameras or :data:`MAX_MARKS` marks,
        duplicate mark ids, observations naming an unknown camera.

    """
    top = _mapping(document, 'the document', source)
    _unknown_keys(top, _TOP_KEYS, 'the document', source)
    units = top.get('units')
    if units is not None and not isinstance(units, (str, numbers.Real)):
        raise ValueError(f'{source}: units must be text, got {_short(units)}')
    model = top.get('model')
    if model is not None and not (isinstance(model, str) and model in MODELS):
        raise ValueError(f'{source}: model must be one of {", ".join(MODELS)}, got '
                         f'{_short(model)}')
    cameras = _mapping(top.get('cameras'), 'cameras', source)
    if not cameras:
        raise ValueError(f'{source}: cameras is empty')
    if len(cameras) > MAX_CAMERAS:
        raise ValueError(f'{source}: {len(cameras)} cameras, more than the {MAX_CAMERAS} '
                         'an observation file may have')
    names, principal_points, anchors, without = [], [], [], []
    for name, entry in cameras.items():
        if not isinstance(name, (str, numbers.Integral)) or isinstance(name, bool):
            raise ValueError(f'{source}: camera names must be text, got {_short(name)}')
        where = f'camera {_short(name)}'
        entry = _mapping(entry, where, source)
        _unknown_keys(entry, _CAMERA_KEYS, where, source)
        if 'principal_point' not in entry:
            raise ValueError(f'{source}: {where} has no principal_point')
        names.append(str(name))
        principal_points.append(_pair(entry['principal_point'], f'{where} principal_point',
                                      source))
        if 'anchor' in entry:
            anchors.append(_pair(entry['anchor'], f'{where} anchor', source))
        else:
            without.append(str(name))
    if len(set(names)) != len(names):
        raise ValueError(f'{source}: camera names must be unique, got {_listing(names)}')
    index = {name: j for j, (name, _) in enumerate(cameras.items())}
    n = len(names)

    marks = top.get('marks')
    if not isinstance(marks, list) or not marks:
        raise ValueError(f'{source}: marks must be a non-empty list')
    if len(marks) > MAX_MARKS:
        raise ValueError(f'{source}: {len(marks)} marks, more than the {MAX_MARKS} an '
                         'observation file may have')
    # One pass over the marks collects flat lists; the arrays are filled at once.
    ids, cells, values, reference_rows, reference_values = [], [], [], [], []
    known_keys = _MARK_KEY_SET.issuperset
    for m, mark in enumerate(marks):
        if type(mark) is not dict or not known_keys(mark) or 'id' not in mark:
            _check_mark(mark, m, source)
        mark_id = mark['id']
        if type(mark_id) is not int and type(mark_id) is not str:
            _check_id(mark_id, f'marks[{m}]', source)
        reference = mark.get('reference')
        if reference is not None:
            if not _is_pair(reference):
                reference = _pair(reference, f'mark {_short(mark_id)} reference', source)
            reference_rows.append(m)
            reference_values += reference
        seen = mark.get('observations')
        if type(seen) is not dict:
            seen = _mapping(seen, f'mark {_short(mark_id)} observations', source)
        for camera, value in seen.items():
            j = index.get(camera)
            if j is None:
                raise ValueError(f'{source}: mark {_short(mark_id)} observations name an '
                                 f'unknown camera {_short(camera)} (cameras: '
                                 f'{_listing(names)})')
            if not _is_pair(value):
                value = _pair(value, f'mark {_short(mark_id)} observation of {names[j]}',
                              source)
            cells.append(m * n + j)
            values += value
        ids.append(mark_id)

    observations = np.full((len(marks) * n, 2), np.nan)
    observations[np.asarray(cells, dtype=np.intp)] = _as_array(
        values, lambda k: f'mark {_short(ids[cells[k] // n])} observation of '
        f'{names[cells[k] % n]}', source)
    references = None
    if reference_rows:
        references = np.full((len(marks), 2), np.nan)
        references[np.asarray(reference_rows, dtype=np.intp)] = _as_array(
            reference_values, lambda k: f'mark {_short(ids[reference_rows[k]])} reference',
            source)
    if len(set(ids)) != len(ids):
        counts: Dict[Union[int, str], int] = {}
        for mark_id in ids:
            counts[mark_id] = counts.get(mark_id, 0) + 1
        repeated = [mark_id for mark_id, count in counts.items() if count > 1]
        raise ValueError(f'{source}: mark ids must be unique; {len(repeated)} repeated: '
                         f'{_listing(sorted(repeated, key=str))}')
    return ObservationSet(
        source=source, units=None if units is None else str(units), model=model,
        camera_names=tuple(names), principal_points=np.array(principal_points),
        anchors=np.array(anchors) if not without else None,
        cameras_without_anchor=tuple(without), mark_ids=tuple(ids),
        observations=observations.reshape(len(marks), n, 2), references=references)


# --------------------------------------------------------------------------
# Files and text
# --------------------------------------------------------------------------

def parse_observation_text(text: Union[str, bytes, bytearray, memoryview],
                           source: str = '<text>', *,
                           progress: Optional[Callable[[float], object]] = None
                           ) -> ObservationSet:
    """
    Parse and validate the text (or UTF-8 bytes) of an observation file.

    Parameters
    ----------
    text : str or bytes
        The YAML document.
    source : str
        Name used in error messages.
    progress : callable, optional
        Called with the fraction of the text parsed (0..1), every 65,536
        parser events (about 0.7 MB) and once with 1.0 at the end of parsing.
        An exception it raises ends the load and propagates (a way to cancel).

    Returns
    -------
    ObservationSet

    Raises
    ------
    ValueError
        If the text is beyond a bound of the module docstring, not UTF-8,
        not valid YAML or not a valid observation file.

    """
    if isinstance(text, (bytes, bytearray, memoryview)):
        if len(text) > MAX_FILE_BYTES:
            raise ValueError(f'{source}: {len(text)} bytes, more than the {MAX_FILE_BYTES} '
                             'an observation file may have')
        try:
            text = bytes(text).decode('utf-8-sig')
        except UnicodeDecodeError as exc:
            raise ValueError(f'{source}: not UTF-8 text (byte {exc.start}: {exc.reason})') \
                from None
    elif not isinstance(text, str):
        raise ValueError(f'{source}: an observation file is text, got {type(text).__name__}')
    elif len(text) > MAX_FILE_BYTES:
        raise ValueError(f'{source}: {len(text)} characters, more than the {MAX_FILE_BYTES} '
                         'an observation file may have')
    try:
        document = _load_yaml(text, source, progress)
        return parse_observations(document, source=source)
    except MemoryError:
        raise ValueError(f'{source}: not enough memory to read it ({len(text)} '
                         'characters)') from None


def _read_bytes(path):
    """Return a regular file's bytes, at most MAX_FILE_BYTES; never block on a FIFO."""
    descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, 'O_CLOEXEC', 0))
    with os.fdopen(descriptor, 'rb') as stream:
        status = os.fstat(stream.fileno())
        if stat.S_ISDIR(status.st_mode):
            raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), path)
        if not stat.S_ISREG(status.st_mode):
            raise OSError(errno.EINVAL, 'Not a regular file', path)
        if status.st_size > MAX_FILE_BYTES:
            raise ValueError(f'{path}: {status.st_size} bytes, more than the '
                             f'{MAX_FILE_BYTES} an observation file may have')
        data = stream.read(MAX_FILE_BYTES + 1)
    if len(data) > MAX_FILE_BYTES:
        raise ValueError(f'{path}: more than the {MAX_FILE_BYTES} bytes an observation '
                         'file may have')
    return data


def read_observations(path: Union[str, os.PathLike[str]], *,
                      progress: Optional[Callable[[float], object]] = None) -> ObservationSet:
    """
    Read and validate an observation file.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file.
    progress : callable, optional
        See :func:`parse_observation_text`.

    Returns
    -------
    ObservationSet

    Raises
    ------
    OSError
        If the file cannot be read, is a directory or not a regular file.
    ValueError
        If it is beyond a bound of the module docstring, not UTF-8, not valid
        YAML or not a valid observation file.

    """
    path = os.fspath(path)
    return parse_observation_text(_read_bytes(path), str(path), progress=progress)
