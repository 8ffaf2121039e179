# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""A tool's ROS domain: free, its own, kept by its children, never the exported one."""

import fcntl
import os
import signal
import socket
import subprocess
import sys

import pytest
from stereo_normal_ros.tools import ros_env
from waiting import HANG_GUARD_S, wait_until

_SHOW = ('from stereo_normal_ros.tools import ros_env; '
         'print(ros_env.configure_ros_environment()); print(ros_env.domain_note())')


def _configure_in_a_child(**variables):
    """Return (domain, note) that configure_ros_environment() gives a fresh process."""
    environment = {key: value for key, value in os.environ.items()
                   if key != ros_env.INHERITED_DOMAIN_VARIABLE}
    environment.update(variables)
    result = subprocess.run([sys.executable, '-c', _SHOW], env=environment,
                            capture_output=True, text=True, timeout=HANG_GUARD_S, check=True)
    domain, note = result.stdout.splitlines()
    return int(domain), note


def _domain_ports(domain_id):
    return [7400 + 250 * domain_id, 7410 + 250 * domain_id, 7410 + 250 * domain_id + 2 * 7]


def test_the_suite_runs_in_a_claimed_domain_other_than_the_exported_one():
    claim = ros_env.claimed_domain()
    assert claim is not None and not claim.inherited
    assert os.environ['ROS_DOMAIN_ID'] == str(claim.domain_id)
    assert claim.domain_id in ros_env.DOMAIN_IDS
    assert str(claim.domain_id) != (claim.caller_domain or '')
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    # Held for the whole run: nobody else can take its lock.
    directory = ros_env._lock_directory()
    with open(directory / f'domain-{claim.domain_id}.lock', 'rb') as other:
        with pytest.raises(BlockingIOError):
            fcntl.flock(other.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


def test_a_tool_never_takes_the_exported_domain_nor_the_suites():
    ours = ros_env.claimed_domain().domain_id
    exported = next(d for d in ros_env.DOMAIN_IDS if d != ours)
    domain, note = _configure_in_a_child(ROS_DOMAIN_ID=str(exported))
    assert domain not in (exported, ours)
    assert note == (f'ROS_DOMAIN_ID {domain} (a free domain of its own; the exported '
                    f'ROS_DOMAIN_ID {exported} is not used), localhost only')
    domain, note = _configure_in_a_child(ROS_DOMAIN_ID='')
    assert domain != ours and note == f'ROS_DOMAIN_ID {domain} (a free domain of its own), ' \
        'localhost only'


def test_a_child_keeps_its_parent_tools_domain():
    environment = ros_env.child_environment()
    assert environment[ros_env.INHERITED_DOMAIN_VARIABLE] == os.environ['ROS_DOMAIN_ID']
    result = subprocess.run([sys.executable, '-c', _SHOW], env=environment,
                            capture_output=True, text=True, timeout=HANG_GUARD_S, check=True)
    domain, note = result.stdout.splitlines()
    assert domain == os.environ['ROS_DOMAIN_ID']
    assert note == f"ROS_DOMAIN_ID {domain} (the parent tool's domain), localhost only"
    # A mark that does not match the exported domain is not a parent's: choose again.
    other, note = _configure_in_a_child(**{'ROS_DOMAIN_ID': '5',
                                           ros_env.INHERITED_DOMAIN_VARIABLE: '6'})
    # (A free domain may happen to be 6: what counts is that it was chosen anew.)
    assert other not in (5, int(domain))
    assert note == (f'ROS_DOMAIN_ID {other} (a free domain of its own; the exported '
                    'ROS_DOMAIN_ID 5 is not used), localhost only')


def test_a_domain_with_a_participant_or_a_claim_is_not_free(tmp_path):
    candidates = [d for d in ros_env.DOMAIN_IDS if ros_env.domain_is_free(d)][:4]
    assert len(candidates) == 4
    busy, claimed, exported, free = candidates
    # A participant of `busy` (any of its discovery ports bound), a lock on `claimed`.
    for port in _domain_ports(busy):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as participant:
            participant.bind(('127.0.0.1', port))
            assert not ros_env.domain_is_free(busy)
    assert ros_env.domain_is_free(busy)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as participant, \
            open(tmp_path / f'domain-{claimed}.lock', 'a+b') as other_tool:
        participant.bind(('0.0.0.0', _domain_ports(busy)[2]))
        fcntl.flock(other_tool.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        domain, lock = ros_env._claim_free_domain(tmp_path, candidates, str(exported))
        try:
            assert domain == free
            assert (tmp_path / f'domain-{free}.lock').read_text() == f'{os.getpid()}\n'
        finally:
            lock.close()
        with pytest.raises(OSError, match=r'no free ROS domain among 3'):
            ros_env._claim_free_domain(tmp_path, candidates[:3], str(exported))


def test_settings_that_reach_other_machines_are_removed():
    # Exported by the caller: a domain other than the one this process claimed (the
    # claim starts from the process id: 88 in about one run of a hundred).
    claim = ros_env.claimed_domain()
    exported = '89' if claim is not None and claim.domain_id == 88 else '88'
    environ = {'ROS_DOMAIN_ID': exported, 'ROS_STATIC_PEERS': '192.0.2.7',
               'ROS_DISCOVERY_SERVER': '192.0.2.7:11811', 'ROS_LOCALHOST_ONLY': '0',
               'FASTDDS_DEFAULT_PROFILES_FILE': 'robot.xml', 'CYCLONEDDS_URI': 'robot.xml',
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'LANG': 'C.UTF-8'}
    domain = ros_env.configure_ros_environment(environ)
    assert environ == {'ROS_DOMAIN_ID': domain, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                       'LANG': 'C.UTF-8'}
    assert domain == str(ros_env.claimed_domain().domain_id) != exported


def test_a_profile_the_tool_chose_is_kept_until_it_is_dropped(tmp_path):
    profile = ros_env.default_dds_profile()
    assert profile.name == 'fastdds_large_images.xml' and profile.is_file()
    try:
        assert ros_env.use_dds_profile(profile) == str(profile.resolve())
        environ = {'FASTRTPS_DEFAULT_PROFILES_FILE': 'robot.xml'}
        ros_env.configure_ros_environment(environ)
        assert environ['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(profile.resolve())
        with pytest.raises(FileNotFoundError, match='no Fast DDS profile at'):
            ros_env.use_dds_profile(tmp_path / 'none.xml')
    finally:
        assert ros_env.use_dds_profile('') == ''
    environ = {'FASTRTPS_DEFAULT_PROFILES_FILE': 'robot.xml'}
    ros_env.configure_ros_environment(environ)
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in environ


def test_foreign_participants_are_seen_at_once_by_their_ports(tmp_path):
    domain = next(d for d in ros_env.DOMAIN_IDS if ros_env.domain_is_free(d))
    port = 7410 + 250 * domain + 2 * 3
    assert ros_env.foreign_participant_ports(domain) == []
    # Our own sockets and our children's are ours.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as own:
        own.bind(('127.0.0.1', port))
        child = subprocess.Popen([sys.executable, '-c', (
            'import socket, sys, time; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); '
            f's.bind(("0.0.0.0", {port + 2})); print(flush=True); time.sleep(30)')],
            stdout=subprocess.PIPE, text=True)
        try:
            child.stdout.readline()
            assert ros_env.foreign_participant_ports(domain) == []
        finally:
            child.kill()
            child.wait()
    # A process that is not ours (a daemon: forked twice, its parent gone) is foreign.
    ready = tmp_path / 'pid'
    subprocess.run([sys.executable, '-c', (
        'import os, socket, sys, time\n'
        'if os.fork(): sys.exit(0)\n'
        's = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n'
        f's.bind(("127.0.0.1", {port}))\n'
        f'open({str(ready)!r} + ".tmp", "w").write(str(os.getpid()))\n'
        f'os.rename({str(ready)!r} + ".tmp", {str(ready)!r})\n'
        'time.sleep(30)\n')], check=True, timeout=HANG_GUARD_S)
    wait_until(ready.exists, 'the daemon to bind its socket and write its pid')
    stranger = int(ready.read_text())
    try:
        assert ros_env.foreign_participant_ports(domain) == [port]
    finally:
        os.kill(stranger, signal.SIGKILL)


def test_a_participant_is_waited_for_until_a_child_of_the_process_binds_a_port_of_the_domain():
    domain = next(d for d in ros_env.DOMAIN_IDS if ros_env.domain_is_free(d))
    port = 7410 + 250 * domain + 2 * 5
    # The port is bound by a grandchild (a console script's interpreter, say) after a
    # while; it ends with its parent.
    grandchild = ('import os, socket, time; parent = os.getppid(); time.sleep(0.3); '
                  's = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); '
                  f's.bind(("0.0.0.0", {port}))\n'
                  'while os.getppid() == parent: time.sleep(0.05)\n')
    parent = subprocess.Popen([sys.executable, '-c', (
        f'import subprocess, sys; subprocess.run([sys.executable, "-c", {grandchild!r}])')])
    try:
        assert ros_env.wait_for_participant(parent, HANG_GUARD_S, domain)
        assert port in {bound for bound, _ in ros_env._udp_ports_and_inodes()}
    finally:
        parent.kill()
        parent.wait()
    # One that exits first, or binds nothing in time: False, and soon.
    quitter = subprocess.Popen([sys.executable, '-c', 'pass'])
    assert not ros_env.wait_for_participant(quitter, HANG_GUARD_S, domain)
    idle = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(30)'])
    try:
        assert not ros_env.wait_for_participant(idle, 0.2, domain)
    finally:
        idle.kill()
        idle.wait()


def test_a_child_runs_with_its_output_in_its_log_and_the_tail_is_indented(tmp_path):
    log = tmp_path / 'child.log'
    process = ros_env.start_logged(
        ['-c', "import os, sys; print('\\n'.join(map(str, range(30)))); "
         "print(os.environ['ROS_DOMAIN_ID'], file=sys.stderr)"], log)
    assert process.wait(timeout=HANG_GUARD_S) == 0
    domain = ros_env.configure_ros_environment()
    assert ros_env.log_tail(log, 3) == '    28\n    29\n    ' + domain
    (tmp_path / 'empty.log').write_text('')
    assert ros_env.log_tail(tmp_path / 'empty.log') == '    (the log is empty)'
    assert ros_env.log_tail(tmp_path / 'none.log') == f'    (no log at {tmp_path / "none.log"})'


# A child that ignores SIGINT while it starts, as a background job of a
# non-interactive shell does until its own handler is in place.
_LATE_HANDLER = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print('ignoring', flush=True)
time.sleep(1.0)
signal.signal(signal.SIGINT, lambda signum, frame: sys.exit(0))
time.sleep(60)
"""


def test_a_sigint_the_child_ignored_while_it_started_is_sent_again():
    child = subprocess.Popen([sys.executable, '-c', _LATE_HANDLER], stdout=subprocess.PIPE,
                             text=True)
    try:
        assert child.stdout.readline().strip() == 'ignoring'
        # The first SIGINT is lost; a later one ends it, long before the kill.
        assert ros_env.stop_process(child, 10.0) == ''
        assert child.returncode == 0
    finally:
        if child.poll() is None:
            child.kill()
        child.communicate()


_WAITS = 'import time; print("up", flush=True); time.sleep(60)'


@pytest.fixture
def ctrl_c_in_popen(monkeypatch):
    """Every child start_logged starts gets a Ctrl-C in Popen, once it exists; yield them."""
    started = []
    real_popen = subprocess.Popen

    def popen_then_ctrl_c(*args, **kwargs):
        started.append(real_popen(*args, **kwargs))
        signal.raise_signal(signal.SIGINT)
        return started[-1]
    monkeypatch.setattr(ros_env.subprocess, 'Popen', popen_then_ctrl_c)
    yield started
    for child in started:
        if child.poll() is None:
            child.kill()
        child.wait()


def test_a_ctrl_c_while_a_child_is_started_stops_that_child_before_it_ends_the_tool(
        tmp_path, ctrl_c_in_popen):
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            ros_env.start_logged(['-c', _WAITS], tmp_path / 'child.log')
    finally:
        signal.signal(signal.SIGINT, previous)
    [child] = ctrl_c_in_popen
    # Stopped by start_logged, not by the fixture's clean-up.
    assert child.poll() is not None, 'the child was left running'


def test_a_signal_the_tool_ignores_does_not_stop_the_child_it_starts(tmp_path, ctrl_c_in_popen):
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        child = ros_env.start_logged(['-c', _WAITS], tmp_path / 'child.log')
        assert child.poll() is None
    finally:
        signal.signal(signal.SIGINT, previous)
