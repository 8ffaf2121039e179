# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the compiled kernels share: numba if it imports, how they are compiled, run and warmed up.

:mod:`stereo_normal_ros.core.kernels.pairs` (pairs) and
:mod:`stereo_normal_ros.core.kernels.tracks` (tracks) each keep a numpy
reference that computes the same bytes; where numba cannot be imported,
:data:`NUMBA_UNAVAILABLE` says why and they run that reference. Both take
their backend, their compilation options (no fast-math flag, cached on
disk), their per-thread scratch buffers, the read-only input view that keeps
numba to one compilation, and their warm-up (:func:`warm_up_kernels`) from
here; the pair kernel also its two threads (:func:`run_in_two_threads`).
"""

import itertools
import threading
import time
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import numpy as np

# Why numba is not used (None when it is).
NUMBA_UNAVAILABLE: Optional[str]
try:
    import numba
except Exception as exc:    # noqa: B902 - any failure to import numba means numpy
    numba = None
    NUMBA_UNAVAILABLE = f'numba cannot be imported ({exc!r}); using the numpy kernel'
else:
    NUMBA_UNAVAILABLE = None

__all__ = ['BACKENDS', 'NUMBA_UNAVAILABLE', 'ThreadScratch', 'backend_or_default', 'cache_error',
           'default_backend', 'describe', 'float32_limit', 'jit', 'numba', 'numpy_report',
           'read_only', 'require_numba', 'run_in_two_threads', 'serve_numpy', 'warm_up_kernels',
           'warm_up_report']

#: Implementations of a kernel: both compute the same bytes.
BACKENDS = ('numba', 'numpy')

# No fast-math flag. 'contract' (fused multiply-add) and 'reassoc' round
# differently from the reference's separate operations in their order, so
# bit-identity would hold by chance, not by construction (they gained ~5 % on
# cache-resident data and nothing at memory speed); 'arcp' and 'nsz' changed
# nothing; True drops the NaN tests. error_model='numpy' makes 1 / 0 = inf
# instead of raising ZeroDivisionError, a check that kept the loop scalar.
_JIT_OPTIONS = {'nogil': True, 'error_model': 'numpy', 'fastmath': False}
_CACHE_ERRORS: List[str] = []


def jit(function: Callable[..., Any], **options: Any) -> Any:
    """Compile ``function`` with numba, cached on disk where that is possible."""
    try:
        return numba.njit(cache=True, **_JIT_OPTIONS, **options)(function)
    except RuntimeError as exc:     # no writable cache directory at all
        _CACHE_ERRORS.append(str(exc))
        return numba.njit(cache=False, **_JIT_OPTIONS, **options)(function)


def cache_error() -> Optional[str]:
    """Return why the kernels are not cached on disk, or None."""
    return _CACHE_ERRORS[-1] if _CACHE_ERRORS else None


def float32_limit(value: float) -> float:
    """Return ``value`` rounded to float32 (as a Python float; inf beyond range)."""
    with np.errstate(over='ignore'):
        return float(np.float32(value))


def describe(array: object) -> str:
    """Return an array's dtype, shape and layout for an error message."""
    if not isinstance(array, np.ndarray):
        return type(array).__name__
    layout = 'C-contiguous' if array.flags.c_contiguous else 'strided'
    return f'{array.dtype} {array.shape} ({layout})'


# Background warm-ups still running (core/kernels/warmup.py): while any is,
# the default is the numpy reference, so that nobody waits for a compiler.
_NUMPY_HOLDS: List[object] = []
_HOLDS_LOCK = threading.Lock()


def serve_numpy(token: object, hold: bool) -> None:
    """
    Make the default backend numpy while ``token`` holds it (``hold=False`` releases).

    A background warm-up holds it while it compiles: every call that asks
    for no backend in particular then runs the numpy reference (the same
    bytes) instead of compiling in its own thread. An explicit
    ``backend='numba'`` is unaffected.
    """
    with _HOLDS_LOCK:
        if hold and token not in _NUMPY_HOLDS:
            _NUMPY_HOLDS.append(token)
        elif not hold and token in _NUMPY_HOLDS:
            _NUMPY_HOLDS.remove(token)


def default_backend() -> str:
    """Return the kernel used when none is asked for: 'numba', else 'numpy'."""
    return 'numba' if numba is not None and not _NUMPY_HOLDS else 'numpy'


def backend_or_default(backend: Optional[str]) -> str:
    """Return ``backend`` checked, or the default for None; raise ValueError if unknown."""
    backend = default_backend() if backend is None else backend
    if backend not in BACKENDS:
        raise ValueError(f'backend must be one of {BACKENDS}, got {backend!r}')
    return backend


def require_numba(what: str = 'backend numba') -> None:
    """
    Raise ``ValueError`` if numba cannot be imported.

    Parameters
    ----------
    what : str, optional
        What is not available, for the message (``'<what> is not available: <why>'``).

    Raises
    ------
    ValueError
        When numba is not available, saying why.

    """
    if numba is None:
        raise ValueError(f'{what} is not available: {NUMBA_UNAVAILABLE}')


def read_only(flat: np.ndarray) -> np.ndarray:
    """
    Return ``flat`` as a read-only array (a view where it is writeable).

    One array type for numba whatever the caller's flags: a kernel compiled
    for read-only input is compiled once.
    """
    if flat.flags.writeable:
        flat = flat.view()
        flat.flags.writeable = False
    return flat


class ThreadScratch:
    """
    Per-thread scratch arrays by name, allocated once and grown, never shrunk.

    Kernels may run in several threads at once (two nodes in one process,
    the two threads of :func:`run_in_two_threads`): each thread has its own.
    """

    def __init__(self) -> None:
        self._local = threading.local()

    def array(self, name: str, shape: Tuple[int, ...], dtype: Any = np.float64,
              minimum: int = 0) -> np.ndarray:
        """
        Return this thread's array ``name``, its first ``shape[0]`` rows.

        Parameters
        ----------
        name : str
            Which array.
        shape : tuple of int
            The rows wanted and the shape of a row.
        dtype : numpy dtype, optional
            The array's dtype (float64 by default); fixed per name.
        minimum : int, optional
            Rows to allocate at least when the array is (re)allocated.

        Returns
        -------
        numpy.ndarray, shape ``shape``
            Uninitialised.

        """
        arrays = getattr(self._local, 'arrays', None)
        if arrays is None:
            arrays = self._local.arrays = {}
        array = arrays.get(name)
        if array is None or array.shape[0] < shape[0]:
            array = arrays[name] = np.empty((max(shape[0], minimum),) + tuple(shape[1:]),
                                            dtype=dtype)
        return array[:shape[0]]


def numpy_report() -> Dict[str, Any]:
    """Return the warm-up report where numba is not available (nothing to compile)."""
    return {'backend': 'numpy', 'seconds': 0.0, 'reason': NUMBA_UNAVAILABLE}


def warm_up_report(start: float, compiled: Iterable[Any]) -> Dict[str, Any]:
    """
    Return the warm-up report of compiled kernels called since ``start``.

    Parameters
    ----------
    start : float
        ``time.perf_counter()`` before the kernels were called.
    compiled : iterable of numba dispatchers
        The kernels whose cache misses tell whether anything was compiled.

    Returns
    -------
    dict
        ``backend`` ('numba'), ``version``, ``seconds`` taken,
        ``loaded_from_cache`` (True when nothing had to be compiled) and
        ``cache_error`` (why nothing is cached, or None).

    """
    misses = sum(sum(f.stats.cache_misses.values()) for f in compiled)
    return {'backend': 'numba', 'version': numba.__version__,
            'seconds': time.perf_counter() - start, 'loaded_from_cache': misses == 0,
            'cache_error': cache_error()}


def warm_up_kernels(calls: Callable[[], object], compiled: Iterable[Any]) -> Dict[str, Any]:
    """
    Compile, or load from numba's cache, a module's kernels by calling them once.

    Parameters
    ----------
    calls : callable
        Calls the kernels (``backend='numba'``) on small inputs of every type
        they are compiled for; not called where numba is not available.
    compiled : iterable of numba dispatchers
        The kernels that ``calls`` compiles (see :func:`warm_up_report`).

    Returns
    -------
    dict
        ``backend``, ``seconds`` taken, and for numba ``version``,
        ``loaded_from_cache`` (True when nothing had to be compiled) and
        ``cache_error`` (why nothing is cached, or None); without numba
        ``reason`` (:func:`numpy_report`).

    """
    start = time.perf_counter()
    if numba is None:
        return numpy_report()
    calls()
    return warm_up_report(start, compiled)


class _ChunkPool:
    """
    The calling thread and one worker thread take chunks from one counter.

    A chunk is ``work(start, stop)``, a numba call that releases the GIL. A
    thread that is not scheduled takes no more chunks and the other does
    them, so a busy second core costs at most the chunk in hand, not half
    the job. One job at a time: callers hold :attr:`lock`.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self._changed = threading.Condition()
        self._job: Optional[tuple] = None
        self._generation = 0
        self._busy = False
        self._worker: Optional[threading.Thread] = None

    def run(self, work: Callable[[int, int], Any], count: int, chunk: int) -> List[Any]:
        """Run ``work`` over ``[0, count)`` in ``chunk``-sized parts; return the results."""
        job: tuple = (work, count, chunk, itertools.count(), [], [])
        with self._changed:
            if self._worker is None or not self._worker.is_alive():
                self._worker = threading.Thread(target=self._serve, daemon=True,
                                                name='stereo_normal_ros kernel')
                self._worker.start()
            self._job = job
            self._generation += 1
            self._changed.notify_all()
        try:
            self._take(job)
        finally:
            # Never return while the worker still works on this job's arrays,
            # and keep no reference to them afterwards.
            with self._changed:
                while self._busy:
                    self._changed.wait()
                self._job = None
        if job[5]:
            raise job[5][0]
        return job[4]

    @staticmethod
    def _take(job):
        work, count, chunk, counter, results, _ = job
        while True:
            start = next(counter) * chunk
            if start >= count:
                return
            results.append(work(start, min(start + chunk, count)))

    def _serve(self):
        seen = 0
        while True:
            with self._changed:
                while self._generation == seen:
                    self._changed.wait()
                seen = self._generation
                job = self._job
                if job is None:     # finished before this thread woke
                    continue
                self._busy = True
            try:
                self._take(job)
            except BaseException as exc:    # noqa: B902 - handed to the caller
                job[5].append(exc)
            finally:
                job = None
                with self._changed:
                    self._busy = False
                    self._changed.notify_all()


_POOL = _ChunkPool()


def run_in_two_threads(work: Callable[[int, int], Any], count: int, chunk: int) -> List[Any]:
    """
    Run ``work(start, stop)`` over ``[0, count)``, on this thread and a worker.

    Parameters
    ----------
    work : callable
        ``work(start, stop)`` handles items ``start:stop`` and returns a
        result; it should release the GIL (a ``nogil`` numba function).
    count : int
        Number of items.
    chunk : int
        Items per call of ``work``; threads take chunks as they come free.

    Returns
    -------
    list
        The results of the calls, in no particular order. When another call
        is already running (from another thread) this one runs in the
        calling thread alone.

    """
    if count <= 0:
        return []
    if not _POOL.lock.acquire(blocking=False):
        return [work(start, min(start + chunk, count)) for start in range(0, count, chunk)]
    try:
        return _POOL.run(work, count, chunk)
    finally:
        _POOL.lock.release()
