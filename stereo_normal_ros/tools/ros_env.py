# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Where and how the package's tools run rclpy: localhost DDS, a free domain of their own.

Every tool that starts rclpy and nodes of its own (the demo, ``bench-node``,
``soak-node``, the test suite, the bag generator) calls
:func:`configure_ros_environment` before rclpy is imported. It keeps DDS
discovery on this machine and chooses a *free* ROS domain for the tool,
whatever the caller exported: not the caller's ``ROS_DOMAIN_ID`` (a live
robot's graph, typically), no DDS participant of anyone in it on this
machine, and not claimed by another tool running at the same time. The
tool says which in its first output line (:func:`domain_note`). Its node
subprocesses are started with :func:`child_environment`, which marks the
environment so that a child keeps its parent's domain instead of choosing
again, and stopped with :func:`stop_process`. The shipped parameter file is
found by :func:`default_config_file`, the shipped Fast DDS profile (what the
launch files apply) by :func:`default_dds_profile`; a tool that measures
with it says so with :func:`use_dds_profile`.

Free is checked the way DDS allocates ports (the RTPS well-known ports of
Fast DDS and Cyclone DDS): a participant of domain ``d`` binds UDP port
``7400 + 250 d`` (discovery multicast, unless discovery is localhost-only)
and ``7410 + 250 d + 2 i`` (discovery unicast of participant index ``i``).
A domain whose multicast port or one of the first :data:`PARTICIPANT_INDICES`
unicast ports cannot be bound has someone in it. A tool claims its domain
with an exclusive ``flock`` on ``domain-<d>.lock`` in a directory of the
user's (``$XDG_RUNTIME_DIR`` or the temporary directory), held until the
process exits; the domains are :data:`DOMAIN_IDS`, 1..101 (the range whose
ports stay below Linux's ephemeral ports).
"""

import contextlib
from dataclasses import dataclass
import errno
import fcntl
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

__all__ = ['child_environment', 'claimed_domain', 'configure_ros_environment',
           'default_config_file', 'domain_is_free', 'domain_note', 'DOMAIN_IDS',
           'DomainClaim', 'foreign_participant_ports', 'INHERITED_DOMAIN_VARIABLE',
           'default_dds_profile', 'DDS_PROFILE_VARIABLE', 'log_tail', 'PARTICIPANT_INDICES',
           'shut_down_client', 'start_logged', 'stop_process', 'use_dds_profile',
           'wait_for_participant']

# The package's source tree (the folder holding stereo_normal_ros/).
_PACKAGE_ROOT = pathlib.Path(__file__).resolve().parents[2]

#: The ROS domains a tool chooses from.
DOMAIN_IDS = range(1, 102)
#: Participant indices whose discovery unicast port is probed per domain.
PARTICIPANT_INDICES = 32
#: Set by :func:`child_environment` to the domain a tool's child must keep.
INHERITED_DOMAIN_VARIABLE = 'STEREO_NORMAL_ROS_TOOL_DOMAIN'
# Settings that would take a tool's participants to other machines or to
# another graph (static peers, a discovery server, vendor profiles).
_FOREIGN_GRAPH_VARIABLES = (
    'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT', 'ROS_LOCALHOST_ONLY',
    'FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE', 'CYCLONEDDS_URI')
#: The variable Fast DDS (ROS 2 Jazzy) reads its XML profile file from.
DDS_PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
_PORT_BASE = 7400
_PORT_DOMAIN_GAIN = 250
_PORT_UNICAST_OFFSET = 10
_PORT_PARTICIPANT_GAIN = 2


@dataclass(frozen=True)
class DomainClaim:
    """
    The ROS domain of this process.

    Attributes
    ----------
    domain_id : int
    caller_domain : str or None
        The ``ROS_DOMAIN_ID`` the caller had exported, if any.
    inherited : bool
        True when a parent tool chose the domain (this process is its child).

    """

    domain_id: int
    caller_domain: object
    inherited: bool


_claim = None           # this process's DomainClaim
_dds_profile = None     # the Fast DDS profile file this tool chose (use_dds_profile)
_lock_file = None       # the open, flock'ed lock file that holds it


def _ports(domain_id):
    base = _PORT_BASE + _PORT_DOMAIN_GAIN * domain_id
    return [base] + [base + _PORT_UNICAST_OFFSET + _PORT_PARTICIPANT_GAIN * index
                     for index in range(PARTICIPANT_INDICES)]


def domain_is_free(domain_id):
    """
    Return whether no DDS participant on this machine uses ``domain_id``.

    Tries to bind (and releases) the domain's discovery multicast port and
    the discovery unicast ports of its first :data:`PARTICIPANT_INDICES`
    participants, as DDS allocates them; any port in use means a participant.
    """
    for port in _ports(domain_id):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(('0.0.0.0', port))
            except OSError as exc:
                if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                    return False
                raise
    return True


def _udp_ports_and_inodes():
    """Yield (port, socket inode) of every bound UDP socket of this machine (from /proc)."""
    for table in ('/proc/net/udp', '/proc/net/udp6'):
        try:
            with open(table, encoding='ascii') as stream:
                lines = stream.read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9:
                yield int(fields[1].rsplit(':', 1)[1], 16), int(fields[9])


def _own_process_tree(root=None):
    """Return the id of ``root`` (default: this process) and those of its descendants (/proc)."""
    parents = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open(f'/proc/{entry}/stat', encoding='ascii', errors='replace') as stat:
                    parents[int(entry)] = int(stat.read().rsplit(')', 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    tree = {os.getpid() if root is None else int(root)}
    grown = True
    while grown:
        children = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= children
        grown = bool(children)
    return tree


def _socket_inodes(pids):
    inodes = set()
    for pid in pids:
        try:
            descriptors = os.listdir(f'/proc/{pid}/fd')
        except OSError:
            continue
        for descriptor in descriptors:
            try:
                link = os.readlink(f'/proc/{pid}/fd/{descriptor}')
            except OSError:
                continue
            if link.startswith('socket:['):
                inodes.add(int(link[8:-1]))
    return inodes


def foreign_participant_ports(domain_id):
    """
    Return the ports of ``domain_id`` bound by processes other than this tool's own.

    This process and its descendants (the tool's nodes) are its own; any
    other socket bound to one of the domain's 250 DDS ports on this machine
    belongs to a participant someone else started. Unlike the ROS graph,
    which learns of a participant only after discovery (up to one
    announcement period, seconds), this is known at once. Read from
    ``/proc`` (Linux); empty where it cannot be read.

    Returns
    -------
    list of int
        Sorted port numbers.

    """
    base = _PORT_BASE + _PORT_DOMAIN_GAIN * int(domain_id)
    bound = [(port, inode) for port, inode in _udp_ports_and_inodes()
             if base <= port < base + _PORT_DOMAIN_GAIN]
    if not bound:
        return []
    ours = _socket_inodes(_own_process_tree())
    return sorted({port for port, inode in bound if inode not in ours})


def wait_for_participant(process, timeout_s, domain_id=None):
    """
    Wait until ``process`` (or a child of it) has made its DDS participant.

    A tool makes its own participant after its nodes': with localhost
    discovery a participant learns of one made after it only at its next
    periodic announcement (Fast DDS: up to 3 s later), while one made after
    the others finds them with its first announcements. A participant binds
    its domain's discovery ports at once, so it is seen in ``/proc`` before
    the graph knows it (as in :func:`foreign_participant_ports`).

    Parameters
    ----------
    process : subprocess.Popen
        The node's process.
    timeout_s : float
        The longest wait, s.
    domain_id : int, optional
        The domain (default ``ROS_DOMAIN_ID``).

    Returns
    -------
    bool
        True once it has; False when it exited first, after ``timeout_s``,
        or where ``/proc`` cannot be read (the caller goes on either way:
        discovery then only takes longer).

    """
    base = _PORT_BASE + _PORT_DOMAIN_GAIN * int(
        os.environ.get('ROS_DOMAIN_ID', '0') if domain_id is None else domain_id)
    if not os.path.exists('/proc/net/udp'):
        return False
    end = time.monotonic() + timeout_s
    while process.poll() is None:
        bound = {inode for port, inode in _udp_ports_and_inodes()
                 if base <= port < base + _PORT_DOMAIN_GAIN}
        if bound & _socket_inodes(_own_process_tree(process.pid)):
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.02)
    return False


def _lock_directory():
    runtime = os.environ.get('XDG_RUNTIME_DIR')
    if runtime and os.path.isdir(runtime) and os.access(runtime, os.W_OK):
        directory = pathlib.Path(runtime) / 'stereo_normal_ros'
    else:
        directory = pathlib.Path(tempfile.gettempdir()) / f'stereo_normal_ros-{os.getuid()}'
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    return directory


def _try_claim(directory, domain_id):
    """Return the flock'ed lock file of `domain_id` if this process gets it, else None."""
    lock = open(directory / f'domain-{domain_id}.lock', 'a+b')
    try:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        return None
    return lock


def claimed_domain():
    """Return this process's :class:`DomainClaim`, or None before it is configured."""
    return _claim


def configure_ros_environment(environ=None):
    """
    Keep DDS discovery on this machine, in a free domain of this tool's own.

    Sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and removes settings
    that reach other machines or graphs (``ROS_STATIC_PEERS``,
    ``ROS_DISCOVERY_SERVER``, DDS profile files, ...), then sets the profile
    the tool chose itself (:func:`use_dds_profile`), if any. In a child of a tool
    (:func:`child_environment`) it keeps the parent's ``ROS_DOMAIN_ID``;
    otherwise it claims, once per process, a free domain of
    :data:`DOMAIN_IDS` (not the caller's ``ROS_DOMAIN_ID``, no participant
    in it on this machine, not claimed by another tool) and sets
    ``ROS_DOMAIN_ID`` to it, whatever the caller exported. Call before
    rclpy is imported.

    Parameters
    ----------
    environ : dict, optional
        The environment to change (default ``os.environ``).

    Returns
    -------
    str
        The domain id in use.

    Raises
    ------
    OSError
        If every domain is in use, or no lock directory can be made.

    """
    global _claim, _lock_file
    environ = os.environ if environ is None else environ
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    for name in _FOREIGN_GRAPH_VARIABLES:
        environ.pop(name, None)
    if _dds_profile is not None:
        environ[DDS_PROFILE_VARIABLE] = _dds_profile
    caller = environ.get('ROS_DOMAIN_ID')
    if _claim is not None:
        environ['ROS_DOMAIN_ID'] = str(_claim.domain_id)
        return environ['ROS_DOMAIN_ID']
    inherited = environ.get(INHERITED_DOMAIN_VARIABLE)
    if inherited is not None and inherited == caller and inherited.isdigit():
        _claim = DomainClaim(int(inherited), caller, True)
        return inherited
    directory = _lock_directory()
    start = os.getpid() % len(DOMAIN_IDS)
    candidates = list(DOMAIN_IDS[start:]) + list(DOMAIN_IDS[:start])
    domain_id, _lock_file = _claim_free_domain(directory, candidates, caller)
    _claim = DomainClaim(domain_id, caller, False)
    environ['ROS_DOMAIN_ID'] = str(domain_id)
    return environ['ROS_DOMAIN_ID']


def _claim_free_domain(directory, candidates, caller):
    """
    Return the first free domain of `candidates` and its flock'ed lock file.

    Free: not `caller` (the exported ROS_DOMAIN_ID), its lock in `directory`
    taken by this call, and :func:`domain_is_free`. Raises OSError if none is.
    """
    for domain_id in candidates:
        if str(domain_id) == (caller or '').strip():
            continue
        lock = _try_claim(directory, domain_id)
        if lock is None:
            continue
        if not domain_is_free(domain_id):
            lock.close()
            continue
        lock.seek(0)
        lock.truncate()
        lock.write(f'{os.getpid()}\n'.encode())
        lock.flush()
        return domain_id, lock
    raise OSError(errno.EADDRINUSE, f'no free ROS domain among {len(candidates)} '
                  f'({min(candidates)}..{max(candidates)}): each has a DDS participant on '
                  'this machine, is the exported ROS_DOMAIN_ID or is claimed by another tool '
                  f'(locks in {directory})')


def use_dds_profile(path: str | os.PathLike | None) -> str:
    """
    Apply a Fast DDS XML profile file to this tool's participants and its children's.

    :func:`configure_ros_environment` drops the profile files a caller
    exported; this is one the tool chose (the shipped one is loopback and
    shared memory only). Call before rclpy creates this process's first
    participant: Fast DDS reads the file once per process.

    Parameters
    ----------
    path : str or path-like or None
        The profile file; None or '': none (Fast DDS's default transports).

    Returns
    -------
    str
        The absolute path in use, '' for none.

    Raises
    ------
    FileNotFoundError
        If ``path`` names no file.

    """
    global _dds_profile
    if path is None or str(path) == '':
        _dds_profile = None
        os.environ.pop(DDS_PROFILE_VARIABLE, None)
        return ''
    profile = pathlib.Path(path)
    if not profile.is_file():
        raise FileNotFoundError(f'no Fast DDS profile at {profile}')
    _dds_profile = str(profile.resolve())
    os.environ[DDS_PROFILE_VARIABLE] = _dds_profile
    return _dds_profile


def domain_note():
    """
    Return what a tool says about its domain in its first line.

    For example ``ROS_DOMAIN_ID 37 (a free domain of its own; the exported
    ROS_DOMAIN_ID 88 is not used), localhost only``.
    """
    claim = _claim
    if claim is None:
        return 'ROS_DOMAIN_ID not configured'
    if claim.inherited:
        how = "the parent tool's domain"
    elif claim.caller_domain not in (None, ''):
        how = (f'a free domain of its own; the exported ROS_DOMAIN_ID '
               f'{claim.caller_domain} is not used')
    else:
        how = 'a free domain of its own'
    return f'ROS_DOMAIN_ID {claim.domain_id} ({how}), localhost only'


def child_environment():
    """
    Return the environment for a child process of this tool (a node, the relay).

    This process's environment (after :func:`configure_ros_environment`,
    which it calls), with the package on ``PYTHONPATH`` and marked so that
    the child keeps this process's ``ROS_DOMAIN_ID``.
    """
    domain = configure_ros_environment()
    environment = dict(os.environ)
    environment[INHERITED_DOMAIN_VARIABLE] = domain
    environment['PYTHONPATH'] = os.pathsep.join(
        [str(_PACKAGE_ROOT)]
        + [p for p in environment.get('PYTHONPATH', '').split(os.pathsep) if p])
    return environment


def shut_down_client(executor, node, context):
    """Shut a tool's own rclpy client down: its executor, node and context (None: skipped)."""
    if executor is not None:
        executor.shutdown(timeout_sec=1.0)
    if node is not None:
        node.destroy_node()
    if context is not None:
        context.try_shutdown()


def spin_until_interrupted(make_node):
    """
    Run a bench's helper node in this process until SIGINT or a shutdown; return 0.

    Keeps discovery on this machine (:func:`configure_ros_environment`),
    initialises rclpy, spins the node ``make_node()`` returns, and cleans up
    quietly however the spin ends. For the subprocesses the benches start
    (the bare relays), shaped like the node's own entry point, with its
    process-wide settings (:func:`stereo_normal_ros.ros.runtime.run_node`):
    freed memory kept for reuse and the start-up's objects frozen, so that
    a relay, the floor under a node, does not pay costs the node does not.
    """
    configure_ros_environment()
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from stereo_normal_ros.ros.runtime import retain_freed_memory, StartUpObjects

    retain_freed_memory()
    rclpy.init()
    node = None
    try:
        node = make_node()
        StartUpObjects.freeze()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # A repeated SIGINT (stop_process) must not interrupt the clean-up.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def node_command(executable):
    """
    Return the arguments of ``python`` that run one of the package's executables, as installed.

    Through :mod:`stereo_normal_ros.ros.executables`, whose signal handlers
    are in place before anything heavy is imported: a node stopped while it
    starts ends quietly, as ``ros2 run`` would have it, not with a
    ``KeyboardInterrupt`` traceback from an import.
    """
    return ['-m', 'stereo_normal_ros.ros.executables', executable]


#: How long :func:`start_logged` gives a child it stops again (a signal came meanwhile), s.
_STARTING_STOP_TIMEOUT_S = 10.0


@contextlib.contextmanager
def _signals_held():
    """
    Hold SIGINT and SIGTERM back while the body runs; yield the list of those that came.

    Only in the main thread (where Python runs signal handlers), and only
    signals the process does not ignore.
    """
    came: list = []
    if threading.current_thread() is not threading.main_thread():
        yield came
        return
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}

    def hold(signum, frame):
        came.append(signum)
    for signum, handler in previous.items():
        if handler is not signal.SIG_IGN:
            signal.signal(signum, hold)
    try:
        yield came
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def start_logged(arguments, log_path, environment=None):
    """
    Start ``python <arguments>`` as a child of this tool, its output to ``log_path``.

    stdin is closed, stdout and stderr go to the log, the environment is
    :func:`child_environment`'s with ``environment`` (a dict) added.
    Returns the ``subprocess.Popen``.

    A Ctrl-C or SIGTERM that comes while the child is being started would
    end the tool inside ``Popen``, before the caller holds the child to
    stop it: such a signal waits until the child exists, which is then
    stopped (:func:`stop_process`), and only then reaches the tool.
    """
    env = child_environment()
    env.update(environment or {})
    with open(log_path, 'wb') as log, _signals_held() as came:
        process = subprocess.Popen([sys.executable, *arguments], stdin=subprocess.DEVNULL,
                                   stdout=log, stderr=subprocess.STDOUT, env=env)
    if came:
        stop_process(process, _STARTING_STOP_TIMEOUT_S)
        signal.raise_signal(came[0])
    return process


def log_tail(log_path, lines=10):
    """Return the last ``lines`` of a child's log, indented, for an error message."""
    try:
        text = pathlib.Path(log_path).read_text(encoding='utf-8', errors='replace')
    except OSError:
        return f'    (no log at {log_path})'
    tail = text.strip().splitlines()[-lines:]
    return '\n'.join('    ' + line for line in tail) if tail else '    (the log is empty)'


#: How often :func:`stop_process` repeats its SIGINT while the child runs, s.
RESIGNAL_S = 0.5


def stop_process(process, timeout_s):
    """
    Stop a node subprocess: SIGINT, again every :data:`RESIGNAL_S`, then kill after ``timeout_s``.

    The SIGINT is repeated because one can be lost: a child started by a
    tool that a non-interactive shell runs in the background (a CI script,
    ``nohup``) inherits SIGINT ignored, and ignores it until its own
    handler is in place (the nodes': a fraction of a second after their
    start). A second SIGINT changes nothing for a node that has its first.

    Returns
    -------
    str
        Empty if it stopped cleanly on SIGINT, else what went wrong.

    """
    if process.poll() is not None:
        return f'had already exited with code {process.returncode}'
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0.0:
        process.send_signal(signal.SIGINT)
        try:
            code = process.wait(timeout=min(RESIGNAL_S, left))
            break
        except subprocess.TimeoutExpired:
            pass
    else:
        process.kill()
        process.wait()
        return f'did not stop within {timeout_s:g} s of SIGINT and was killed'
    if code not in (0, -signal.SIGINT, 128 + signal.SIGINT):
        return f'exited with code {code} on SIGINT'
    return ''


def default_config_file():
    """
    Return the shipped parameter file, ``config/stereo_normal.yaml``.

    From the source tree when run from it, else from the installed share
    directory (``ament_index_python``).

    Raises
    ------
    OSError
        If neither is found.

    """
    return _shipped_file('stereo_normal.yaml', 'parameter file')


def default_dds_profile() -> pathlib.Path:
    """
    Return the shipped Fast DDS profile, ``config/fastdds_large_images.xml``.

    The one the launch files apply by default; found as
    :func:`default_config_file` finds the parameter file.
    """
    return _shipped_file('fastdds_large_images.xml', 'Fast DDS profile')


def _shipped_file(name: str, what: str) -> pathlib.Path:
    """Return ``config/<name>`` of the source tree, else of the installed share directory."""
    source = _PACKAGE_ROOT / 'config' / name
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        share = pathlib.Path(get_package_share_directory('stereo_normal_ros'))
    except (ImportError, LookupError, ValueError):
        raise FileNotFoundError(
            f'no default {what}: {source} does not exist and the package '
            'stereo_normal_ros is not installed (ament index)') from None
    installed = share / 'config' / name
    if not installed.is_file():
        raise FileNotFoundError(f'no default {what} at {installed}')
    return installed
