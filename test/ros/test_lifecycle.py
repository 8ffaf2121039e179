# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Both nodes as managed nodes, driven through lifecycle_msgs services over real rclpy."""

import contextlib
import threading

import cv2
from lifecycle_harness import HANG_GUARD_S, LifecycleClient, NodeProcess
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
import numpy as np
from pipeline_harness import header, Pipeline, rig_parameters
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from ros_harness import Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene
from sensor_msgs.msg import Image, PointCloud2

from stereo_normal_ros.ros.images import array_to_image
from stereo_normal_ros.ros.matcher_node import NODE_NAME as MATCHER
from stereo_normal_ros.ros.triangulation_node import NODE_NAME as TRIANGULATION


def _texture(height=240, width=320):
    noise = cv2.GaussianBlur(np.random.default_rng(0).normal(0.0, 1.0, (height, width)).astype(
        np.float32), (0, 0), 1.5)
    return cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


LEFT_IMAGE = _texture()
RIGHT_IMAGE = cv2.warpAffine(LEFT_IMAGE, np.float32([[1, 0, -6.0], [0, 1, 0]]), (320, 240),
                             borderMode=cv2.BORDER_REFLECT)
PRIMARY_STATES = {'unconfigured', 'inactive', 'active', 'finalized'}


class Traffic:
    """Publish a message every ``period_s`` from a thread, stamps ``step`` apart (ns)."""

    def __init__(self, publish, period_s=0.02, step=1):
        self.sent = 0
        self._publish = publish
        self._period = period_s
        self._step = step
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(self._period):
            with self._lock:
                self.sent += self._step
                self._publish(self.sent)

    def mark(self):
        """Return the stamp of the last message sent."""
        with self._lock:
            return self.sent

    @contextlib.contextmanager
    def paused(self):
        """Send nothing inside the block; yield the stamp of the last message sent."""
        with self._lock:
            yield self.sent

    def stop(self):
        """Stop sending."""
        self._stop.set()
        self._thread.join(timeout=5.0)


def _stamp(msg):
    return msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec


class InactiveTakes:
    """
    The stamps of the messages a node's data callbacks took while it was not active.

    What the design promises: a message taken while the node is not active
    is not answered. (A message sent while it is inactive may still be in
    flight when an activation is processed, and then be answered.)
    :meth:`watch` wraps the callbacks of the node's subscriptions of
    ``types`` (``{topic: message type}``, raw bytes deserialized for the
    stamp); call it after every configure, which creates them anew.
    """

    def __init__(self, node, types):
        self.node = node
        self.types = types
        self.stamps = set()
        self._lock = threading.Lock()

    def watch(self):
        """Wrap the callbacks of the node's subscriptions of ``types`` not yet wrapped."""
        for subscription in self.node.subscriptions:
            msg_type = self.types.get(subscription.topic_name)
            if msg_type is None or getattr(subscription.callback, 'watched', False):
                continue

            def watched(msg, original=subscription.callback, msg_type=msg_type):
                before = self.node.active
                original(msg)
                if not before and not self.node.active:     # the callback's check saw it too
                    if isinstance(msg, (bytes, bytearray, memoryview)):
                        msg = deserialize_message(bytes(msg), msg_type)
                    with self._lock:
                        self.stamps.add(_stamp(msg))
            watched.watched = True
            subscription.callback = watched

    def any_between(self, start, end):
        """Return whether a message stamped in (start, end] was taken while not active."""
        with self._lock:
            return any(start < stamp <= end for stamp in self.stamps)


def _set_parameters(spun, client_node, node_name, values):
    """Set parameters through the node's ~/set_parameters service (as ros2 param set)."""
    client = client_node.create_client(SetParameters, f'/{node_name}/set_parameters')
    assert client.wait_for_service(timeout_sec=HANG_GUARD_S)
    request = SetParameters.Request(parameters=[
        Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    assert all(isinstance(p, ParameterMsg) for p in request.parameters)
    future = client.call_async(request)
    assert spun.wait_for(future.done, HANG_GUARD_S)
    return future.result().results


def _run_cycle(spun, lifecycle, received, traffic, ready_again, bad_message, takes):
    """
    Take a node through the whole cycle while ``traffic`` flows; check the outputs.

    ``received()`` returns the outputs so far; ``ready_again()`` makes the
    node ready after a configure (camera info) and returns whether it is;
    ``bad_message()`` sends the node a bad message and returns once it is
    dropped (never an error transition); ``takes`` is the node's
    :class:`InactiveTakes`. Returns the first output of each active period.
    """
    unconfigured_stamps = []
    first_outputs = []

    def answered_after(stamp):
        return spun.wait_for(lambda: any(_stamp(m) > stamp for m in received()), HANG_GUARD_S)

    def active_period():
        stamp = traffic.mark()
        assert answered_after(stamp)
        first_outputs.append(next(m for m in received() if _stamp(m) > stamp))
        bad_message()

    def inactive_period(state):
        assert lifecycle.state() == state
        start = traffic.mark()
        # Wait for traffic to flow past the inactive node.
        assert spun.wait_for(lambda: traffic.mark() >= start + 5, HANG_GUARD_S)
        if state == 'unconfigured':
            # No subscription exists: nothing sent now can ever reach the node.
            unconfigured_stamps.append((start, traffic.mark()))
        else:
            # The node took some of it while inactive (and answers none of those).
            assert spun.wait_for(lambda: takes.any_between(start, traffic.mark()),
                                 HANG_GUARD_S), 'the inactive node took no message'

    assert lifecycle.state() == 'unconfigured'
    assert PRIMARY_STATES <= set(lifecycle.available_states())
    assert set(lifecycle.available_transitions()) == {'configure', 'shutdown'}
    inactive_period('unconfigured')
    assert lifecycle.change('configure')
    takes.watch()
    assert ready_again()
    inactive_period('inactive')
    assert set(lifecycle.available_transitions()) == {'activate', 'cleanup', 'shutdown'}
    for _ in range(2):
        assert lifecycle.change('activate') and lifecycle.state() == 'active'
        active_period()
        assert lifecycle.change('deactivate')
        inactive_period('inactive')
    assert lifecycle.change('cleanup')
    inactive_period('unconfigured')
    assert lifecycle.change('configure')
    takes.watch()
    assert ready_again()
    assert lifecycle.change('activate')
    active_period()
    assert lifecycle.change('shutdown') and lifecycle.state() == 'finalized'
    stamps = [_stamp(m) for m in received()]
    # Nothing sent while the node was unconfigured, nor taken while it was
    # inactive, was answered.
    for start, end in unconfigured_stamps:
        assert not any(start < s <= end for s in stamps), (start, end)
    answered_inactive = sorted(set(stamps) & takes.stamps)
    assert not answered_inactive, f'taken while inactive, and answered: {answered_inactive}'
    return first_outputs


def test_the_triangulation_node_goes_through_every_transition_with_traffic_flowing():
    harness = Harness({'autostart': False})
    truth = scene(50)
    uv_left, uv_right = pixels(truth, LEFT), pixels(truth, RIGHT)
    try:
        assert harness.node.pairs is None and harness.node.state == 'unconfigured'
        lifecycle = LifecycleClient(harness.client, TRIANGULATION, harness.wait_for)
        traffic = Traffic(lambda k: harness.pairs_pub.publish(
            keypoint_cloud(uv_left, uv_right, stamp_ns=k)))

        def bad_message():
            before = harness.node.counts().get('dropped.undecodable', 0)
            harness.pairs_pub.publish(b'\x00\x01\x00\x00' + bytes(range(7, 40)))
            assert harness.wait_for(lambda: harness.node.counts().get(
                'dropped.undecodable', 0) > before, HANG_GUARD_S)

        def received():
            with harness._lock:
                return list(harness.received)

        try:
            outputs = _run_cycle(harness, lifecycle, received, traffic,
                                 harness.send_camera_info, bad_message,
                                 InactiveTakes(harness.node, {'/keypoint_pairs': PointCloud2}))
        finally:
            traffic.stop()
        points = [np.frombuffer(m.data, dtype=np.float32).reshape(-1, 5)[:, :3]
                  for m in outputs]
        np.testing.assert_allclose(points[0], truth, rtol=2e-5, atol=2e-4)
        for other in points[1:]:
            np.testing.assert_array_equal(other, points[0])
        assert harness.node.counts()['dropped.undecodable'] == 3
    finally:
        harness.close()


def test_inactive_keeps_the_rig_and_the_marks_and_the_services_answer_inactive():
    harness = Harness({'autostart': False})
    try:
        lifecycle = LifecycleClient(harness.client, TRIANGULATION, harness.wait_for)
        assert lifecycle.change('configure') and lifecycle.change('activate')
        assert harness.send_camera_info()
        truth = scene(20)
        msg = keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT), stamp_ns=7)
        [before] = harness.send_pairs(msg)
        pairs, marks, correction = (harness.node.pairs, harness.node.marks,
                                    harness.node.correction)
        assert lifecycle.change('deactivate')
        for service in ('clear_observations', 'correct_principal_points'):
            response = harness.call(service)
            assert not response.success
            assert response.message.startswith('inactive: the node is inactive'), service
        assert lifecycle.change('activate')
        # The same handlers, the rig included: answered without new camera info.
        assert (harness.node.pairs, harness.node.marks, harness.node.correction) == (
            pairs, marks, correction)
        [after] = harness.send_pairs(msg)
        assert after.data == before.data
        assert harness.call('clear_observations').success
        assert lifecycle.change('deactivate') and lifecycle.change('cleanup')
        assert harness.node.pairs is None and harness.node.configured is False
        assert not harness.client.get_publishers_info_by_topic('/points') or harness.wait_for(
            lambda: not harness.client.get_publishers_info_by_topic('/points'))
    finally:
        harness.close()


def test_a_bad_parameter_fails_configure_and_a_good_one_then_succeeds(capfd):
    harness = Harness({'autostart': False, 'triangulation_pair': ['left', 'back']})
    try:
        lifecycle = LifecycleClient(harness.client, TRIANGULATION, harness.wait_for)
        assert not lifecycle.change('configure')
        assert lifecycle.state() == 'unconfigured'
        assert 'configure failed: triangulation_pair must name two different cameras' in \
            capfd.readouterr().err
        [result] = _set_parameters(harness, harness.client, TRIANGULATION,
                                   {'triangulation_pair': ['left', 'right']})
        assert result.successful
        assert lifecycle.change('configure') and lifecycle.change('activate')
        assert harness.send_camera_info()
        truth = scene(10)
        [out] = harness.send_pairs(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT)))
        assert out.width == 10
    finally:
        harness.close()


def _images(stamp):
    return {name: array_to_image(image, 'mono8', header(stamp, f'{name}_optical'))
            for name, image in (('left', LEFT_IMAGE), ('right', RIGHT_IMAGE))}


def test_the_matcher_goes_through_every_transition_with_traffic_flowing():
    pipeline = Pipeline(rig_parameters(0.12, extra={'max_features': 500, 'autostart': False}))
    try:
        assert pipeline.matcher.matching is None
        lifecycle = LifecycleClient(pipeline.client, MATCHER, pipeline.wait_for)

        def send(stamp):
            for name, msg in _images(stamp).items():
                pipeline.image_pubs[name].publish(msg)
        traffic = Traffic(send, period_s=0.05, step=1000)

        def received():
            with pipeline._lock:
                return list(pipeline.received['keypoint_pairs'])

        def bad_message():
            # A broken image: dropped, never an error transition.
            def dropped():
                return sum(v for k, v in pipeline.matcher.counts().items()
                           if k.startswith('dropped.'))
            before = dropped()
            with traffic.paused() as last:
                # Between two frames of the traffic, so that it does not disturb it.
                frame = _images(last + 500)
                frame['left'].data = frame['left'].data[:-7]
                for name, msg in frame.items():
                    pipeline.image_pubs[name].publish(msg)
                assert pipeline.wait_for(lambda: dropped() > before, HANG_GUARD_S)

        try:
            outputs = _run_cycle(pipeline, lifecycle, received, traffic, lambda: True,
                                 bad_message, InactiveTakes(pipeline.matcher, {
                                     '/left/image_rect': Image, '/right/image_rect': Image}))
        finally:
            traffic.stop()
        assert len(outputs) == 3
        for other in outputs[1:]:
            assert other.data == outputs[0].data and other.width > 150
    finally:
        pipeline.close()


def test_a_bad_matcher_parameter_fails_configure_and_a_good_one_then_succeeds(capfd):
    pipeline = Pipeline(rig_parameters(0.12, extra={'detector': 'surf', 'autostart': False}))
    try:
        lifecycle = LifecycleClient(pipeline.client, MATCHER, pipeline.wait_for)
        assert not lifecycle.change('configure')
        assert lifecycle.state() == 'unconfigured'
        assert 'configure failed: detector must be one of' in capfd.readouterr().err
        [result] = _set_parameters(pipeline, pipeline.client, MATCHER, {'detector': 'orb'})
        assert result.successful
        assert lifecycle.change('configure') and lifecycle.change('activate')
        [out] = pipeline.send_images({'left': LEFT_IMAGE, 'right': RIGHT_IMAGE}, 5,
                                     encoding='mono8')
        assert out.width > 100
    finally:
        pipeline.close()


@pytest.mark.parametrize('module, node_name', [
    ('stereo_normal_ros.ros.triangulation_node', TRIANGULATION),
    ('stereo_normal_ros.ros.matcher_node', MATCHER)])
@pytest.mark.parametrize('state', ['unconfigured', 'inactive', 'active'])
def test_shutdown_from_every_state_ends_the_process_with_code_0(module, node_name, state):
    node = NodeProcess(module, node_name)
    try:
        lifecycle = node.lifecycle
        assert lifecycle.state() == 'unconfigured', node.describe()
        for label in {'unconfigured': [], 'inactive': ['configure'],
                      'active': ['configure', 'activate']}[state]:
            assert lifecycle.change(label), node.describe()
        assert lifecycle.state() == state, node.describe()
        try:
            replied = lifecycle.change('shutdown')
        except AssertionError:
            # The node answers for a while after its shutdown, then its process
            # ends by design: on a busy machine the answer may not reach us
            # before. Its exit code and output below say whether it shut down.
            replied = None
        code, output = node.finish()
    finally:
        # Never left running: a node of the same name would answer the next test.
        node.close()
    assert replied in (True, None), output
    assert code == 0, output
    assert f'shut down from {state}' in output, output
    assert 'shutting down; counts' in output and 'Traceback' not in output, output


def test_a_transition_id_the_state_does_not_have_is_refused_and_the_node_lives_on():
    node = NodeProcess('stereo_normal_ros.ros.triangulation_node', TRIANGULATION)
    try:
        lifecycle = node.lifecycle
        assert lifecycle.state() == 'unconfigured', node.describe()
        # cleanup and activate need a configured node; 99 is no transition at all.
        for transition_id in (Transition.TRANSITION_CLEANUP, Transition.TRANSITION_ACTIVATE, 99):
            response = lifecycle.request('change_state', ChangeState.Request(
                transition=Transition(id=transition_id)))
            assert response.success is False, node.describe()
            assert lifecycle.state() == 'unconfigured', node.describe()
        assert lifecycle.change('configure') and lifecycle.state() == 'inactive', \
            node.describe()
        try:
            lifecycle.change('shutdown')
        except AssertionError:
            pass    # the process may end before the answer reaches us (see above)
        code, output = node.finish()
    finally:
        node.close()
    assert code == 0, output
    assert 'change_state refused: no transition id 2 from unconfigured (its transitions: ' \
        '1 configure, ' in output, output
    assert 'change_state refused: no transition id 99 from unconfigured' in output, output
    assert 'shut down from inactive' in output and 'Traceback' not in output, output


def test_autostart_false_is_read_only_and_waits_unconfigured():
    harness = Harness({'autostart': False})
    try:
        assert harness.node.state == 'unconfigured'
        [result] = harness.node.set_parameters([Parameter('autostart', value=True)])
        assert not result.successful
        # Nothing of the node's own topics exists yet.
        assert harness.node.pairs is None
        assert not harness.client.get_publishers_info_by_topic('/points')
    finally:
        harness.close()
