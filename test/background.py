# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The long static checks, started in the background once the suite is collected.

mypy, flake8, pep257 and the documentation build read the sources and write
nothing in the package (mypy's cache and the HTML go to a temporary folder of
the test run); each takes seconds of CPU and none depends on another test.
``conftest.py`` starts each check whose test is going to run as soon as the
tests are collected, at the lowest priority, so that it runs on the CPU the
other tests leave idle (most of them wait for nodes). Its test then waits for
the result, with the same hang guard as before; a check still running by then
gets the tests' priority back (or, where a process may not raise a priority,
starts again at it): on a machine busier than its cores it is never starved.
A check whose test runs without a collection (imported on its own) starts
when its result is asked for.
"""

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
from typing import Dict, Iterable, List, Optional, Tuple

from waiting import HANG_GUARD_S

__all__ = ['CHECKS', 'Check', 'start_for', 'stop_all']

PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[1]
#: What the linters check.
SOURCES = ['stereo_normal_ros', 'test', 'launch', 'setup.py']
# The lowest priority: a check runs on the CPU that the tests leave idle.
_NICENESS = 19
_FLAKE8 = ('import json, sys\n'
           'from ament_flake8.main import main_with_errors\n'
           'rc, errors = main_with_errors(argv=sys.argv[2:])\n'
           'open(sys.argv[1], "w").write(json.dumps([rc, errors]))\n')
_PEP257 = ('import sys\n'
           'from ament_pep257.main import main\n'
           'sys.exit(main(argv=sys.argv[1:]))\n')

_scratch: Optional[pathlib.Path] = None


def _scratch_dir() -> pathlib.Path:
    """Return the test run's temporary folder (made once)."""
    global _scratch
    if _scratch is None:
        _scratch = pathlib.Path(tempfile.mkdtemp(prefix='stereo_normal_ros_checks_'))
    return _scratch


class Check:
    """
    One command, run once per test run in the package root; its result for its tests.

    Parameters
    ----------
    name : str
        Its name (and its folder in the test run's temporary folder).
    command : callable
        Returns the argv, given the check's folder.
    tests : iterable of (str, str)
        The (file name, test or fixture user) pairs that use it.

    """

    def __init__(self, name, command, tests: Iterable[Tuple[str, str]]):
        self.name = name
        self._command = command
        self.tests = set(tests)
        self._process: Optional[subprocess.Popen] = None
        self._result: Optional[subprocess.CompletedProcess] = None

    @property
    def folder(self) -> pathlib.Path:
        """Return the check's own directory, for mypy's cache or the HTML."""
        return _scratch_dir() / self.name

    def start(self, niceness: int = _NICENESS) -> None:
        """Start the command (once), in a process group of its own, ``niceness`` lower."""
        if self._process is not None:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        self._process = subprocess.Popen(
            self._command(self.folder), cwd=PACKAGE_ROOT, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
            preexec_fn=(lambda: os.nice(niceness)) if niceness else None)

    def _hurry(self) -> None:
        """Give a check still running the tests' priority: its test waits for it now."""
        try:
            os.setpriority(os.PRIO_PGRP, self._process.pid, 0)
        except ProcessLookupError:
            pass            # it has just finished
        except PermissionError:     # no right to raise a priority: again, at the tests' one
            self.stop()
            self._process = None
            self.start(niceness=0)

    def result(self, timeout_s: float = HANG_GUARD_S) -> subprocess.CompletedProcess:
        """Wait for the command (started now if it was not); return its exit code and output."""
        if self._result is None:
            if self._process is None:
                self.start(niceness=0)
            elif self._process.poll() is None:
                self._hurry()
            try:
                stdout, stderr = self._process.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self._kill()
                stdout, stderr = self._process.communicate()
                raise AssertionError(f'{self.name} did not finish within {timeout_s:g} s (a '
                                     f'hang guard) and was killed; its output:\n{stdout}'
                                     f'{stderr}') from None
            self._result = subprocess.CompletedProcess(
                self._process.args, self._process.returncode, stdout, stderr)
        return self._result

    def _kill(self) -> None:
        try:
            os.killpg(self._process.pid, signal.SIGKILL)    # flake8's workers too
        except ProcessLookupError:
            pass

    def stop(self) -> None:
        """Kill the command (its whole process group) if it still runs."""
        if self._process is not None and self._process.poll() is None:
            self._kill()
            self._process.communicate()


def flake8_errors() -> Tuple[int, List[str]]:
    """Return the flake8 exit code and errors (ament_flake8's ``main_with_errors``)."""
    import json
    result = CHECKS['flake8'].result()
    report = CHECKS['flake8'].folder / 'report.json'
    assert report.is_file(), result.stdout + result.stderr
    rc, errors = json.loads(report.read_text())
    return rc, errors


CHECKS: Dict[str, Check] = {check.name: check for check in (
    Check('mypy', lambda folder: [
        sys.executable, '-m', 'mypy', '--config-file', str(PACKAGE_ROOT / 'setup.cfg'),
        '--cache-dir', str(folder / 'mypy_cache'), 'stereo_normal_ros'],
        [('test_types.py', 'test_mypy_passes_over_the_package')]),
    Check('flake8', lambda folder: [
        sys.executable, '-c', _FLAKE8, str(folder / 'report.json'), *SOURCES],
        [('test_linters.py', 'test_flake8')]),
    Check('pep257', lambda folder: [sys.executable, '-c', _PEP257, *SOURCES],
          [('test_linters.py', 'test_pep257')]),
    Check('docs', lambda folder: [
        sys.executable, '-m', 'sphinx', '-W', '--keep-going', '-b', 'html', '-q',
        str(PACKAGE_ROOT / 'doc'), str(folder / 'html')],
        [('test_docs.py', '*')]),
)}


def start_for(items) -> None:
    """Start the checks that the collected test items use."""
    selected = {(item.path.name, item.name) for item in items}
    files = {name for name, _ in selected}
    for check in CHECKS.values():
        if any(test in selected or (test[1] == '*' and test[0] in files)
               for test in check.tests):
            check.start()


def stop_all() -> None:
    """Kill every check still running and remove the test run's temporary folder."""
    global _scratch
    for check in CHECKS.values():
        check.stop()
    if _scratch is not None:
        shutil.rmtree(_scratch, ignore_errors=True)
        _scratch = None
