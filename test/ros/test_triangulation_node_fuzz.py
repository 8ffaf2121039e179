# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Fuzz: the node against 10,000 random malformed inputs in one run, seed 20261214.

Clouds (keypoint pairs and reference observations), camera infos,
observation files and parameter sets, each mutated at random from a good
one, go to the node's own handlers (the subscription callbacks the executor
calls, and the ``~/set_parameters`` service handler). Afterwards the node
must still be up, must never have failed internally (every bad input is a
counted, named drop or a refusal), and, set back to its parameters and
camera info, must triangulate a good frame over DDS exactly as solution
(18) does.
"""

import math
import string

import numpy as np
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from ros_harness import camera_info, Harness, keypoint_cloud, LEFT, pixels, RIGHT, scene, TOP
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField

from stereo_normal_ros.core.geometry import triangulate

SEED = 20261214
COUNTS = {'keypoint_pairs': 3000, 'reference_observations': 1500, 'camera_info': 2500,
          'observation_file': 1000, 'parameters': 2000}
_DATATYPES = list(range(0, 10))
_FLOATS = [0.0, -0.0, 1.0, -1.0, 1e-300, 1e300, math.inf, -math.inf, math.nan, 640.0, 1e7]


def _mutate_cloud(msg, rng):
    """Break one to three things of a cloud at random."""
    for _ in range(int(rng.integers(1, 4))):
        what = int(rng.integers(0, 11))
        fields = list(msg.fields)
        if what == 0 and fields:
            fields.pop(int(rng.integers(0, len(fields))))
        elif what == 1 and fields:
            fields[int(rng.integers(0, len(fields)))].datatype = int(rng.choice(_DATATYPES))
        elif what == 2 and fields:
            fields[int(rng.integers(0, len(fields)))].offset = int(rng.integers(0, 64))
        elif what == 3 and fields:
            fields[int(rng.integers(0, len(fields)))].count = int(rng.integers(0, 4))
        elif what == 4 and fields:
            fields.append(PointField(name=fields[int(rng.integers(0, len(fields)))].name,
                                     offset=0, datatype=7, count=1))
        elif what == 5:
            msg.point_step = int(rng.integers(0, 64))
        elif what == 6:
            msg.row_step = int(rng.integers(0, 2 ** 20))
        elif what == 7:
            msg.width, msg.height = (int(v) for v in rng.integers(0, 3000, 2))
        elif what == 8:
            cut = int(rng.integers(0, len(msg.data) + 1))
            msg.data = bytes(msg.data[:cut]) + rng.bytes(int(rng.integers(0, 64)))
        elif what == 9:
            msg.is_bigendian = True
        else:
            data = np.frombuffer(bytes(msg.data), dtype=np.uint8).copy()
            if data.size:
                data[rng.integers(0, data.size, 8)] = rng.integers(0, 256, 8)
                msg.data = data.tobytes()
        msg.fields = fields
    return msg


def _keypoint_message(rng):
    truth = scene(int(rng.integers(0, 40)), rng)
    uv_left, uv_right = pixels(truth, LEFT), pixels(truth, RIGHT)
    bad = rng.random(uv_left.shape) < 0.2
    uv_left[bad] = rng.choice(_FLOATS, int(bad.sum()))
    msg = keypoint_cloud(uv_left, uv_right, dtype=np.float32 if rng.random() < 0.5
                         else np.float64)
    return _mutate_cloud(msg, rng) if rng.random() < 0.8 else msg


def _keypoint_bytes(rng):
    """Return what the raw keypoint subscription receives: serialized, maybe damaged."""
    wire = bytearray(serialize_message(_keypoint_message(rng)))
    what = rng.random()
    if what < 0.05:
        del wire[int(rng.integers(0, len(wire))):]                 # truncated
    elif what < 0.10:
        for _ in range(int(rng.integers(1, 4))):                  # bytes flipped
            wire[int(rng.integers(0, len(wire)))] = int(rng.integers(0, 256))
    elif what < 0.12:
        wire = bytearray(rng.bytes(int(rng.integers(0, 200))))     # not CDR at all
    return bytes(wire)


def _observation_message(rng):
    from std_msgs.msg import Header

    from stereo_normal_ros.ros.pointcloud import make_point_cloud
    marks = scene(int(rng.integers(0, 30)), rng)
    columns = np.hstack([pixels(marks, LEFT), pixels(marks, RIGHT), pixels(marks, TOP)])
    bad = rng.random(columns.shape) < 0.1
    columns[bad] = rng.choice(_FLOATS, int(bad.sum()))
    names = ['u_left', 'v_left', 'u_right', 'v_right', 'u_top', 'v_top']
    msg = make_point_cloud(Header(), columns, names, dtype=np.float64)
    return _mutate_cloud(msg, rng) if rng.random() < 0.7 else msg


def _camera_info(rng):
    msg = camera_info(0.12 if rng.random() < 0.5 else 0.0)
    for _ in range(int(rng.integers(1, 4))):
        what = int(rng.integers(0, 7))
        if what == 0:
            k = list(msg.k)
            k[int(rng.integers(0, 9))] = float(rng.choice(_FLOATS))
            msg.k = k
        elif what == 1:
            p = list(msg.p)
            p[int(rng.integers(0, 12))] = float(rng.choice(_FLOATS))
            msg.p = p
        elif what == 2:
            r = list(msg.r)
            r[int(rng.integers(0, 9))] = float(rng.choice(_FLOATS))
            msg.r = r
        elif what == 3:
            msg.d = [float(v) for v in rng.choice(_FLOATS, int(rng.integers(0, 16)))]
        elif what == 4:
            msg.distortion_model = ''.join(rng.choice(list(string.ascii_lowercase + '_'), 8))
        elif what == 5:
            msg.width, msg.height = (int(v) for v in rng.integers(0, 5000, 2))
        else:
            msg.roi.width, msg.roi.height = (int(v) for v in rng.integers(0, 2000, 2))
            msg.roi.do_rectify = bool(rng.random() < 0.5)
    return msg


_FILE_TEXTS = [
    '[' * 1000 + ']' * 1000, '{a: ' * 500 + '1' + '}' * 500, '', '\x00\xff\xfe', '- - - -',
    'cameras: {left: {principal_point: [1' + '0' * 400 + ', 0]}}\nmarks: []\n',
    'cameras: {left: {principal_point: [1e400, 0]}}\nmarks: []\n',
    'cameras: 5\nmarks: 7\n', 'units: [1, 2]\n', 'model: fisheye\n', '&a [*a]',
    'cameras: {left: {principal_point: [0, 0]}}\nmarks: [{id: 1, observations: '
    '{left: [1, 2], nobody: [3, 4]}}]\n',
    'cameras: {left: {principal_point: [0, 0]}, right: {principal_point: [0, 0]}}\n'
    'marks: [{id: 1, observations: {left: [.inf, 2]}}, {id: 1}]\n',
]


def _observation_file(rng, directory, index):
    path = directory / f'fuzz_{index}.yaml'
    choice = int(rng.integers(0, len(_FILE_TEXTS) + 2))
    if choice < len(_FILE_TEXTS):
        text = _FILE_TEXTS[choice]
        if rng.random() < 0.5 and text:
            cut = int(rng.integers(0, len(text)))
            text = text[:cut] + ''.join(rng.choice(list('[]{}:,-\n "0123456789e.'), 5)) \
                + text[cut:]
        path.write_text(text, encoding='utf-8', errors='surrogateescape')
    elif choice == len(_FILE_TEXTS):
        path.write_bytes(rng.bytes(int(rng.integers(0, 2000))))
    else:
        return str(directory / 'does' / 'not' / 'exist.yaml')
    return str(path)


def _random_value(rng):
    kind = int(rng.integers(0, 9))
    if kind == 0:
        return float(rng.choice(_FLOATS + [0.5, 3.0, 50.0]))
    if kind == 1:
        return int(rng.integers(-5, 200))
    if kind == 2:
        return bool(rng.random() < 0.5)
    if kind == 3:
        return ''.join(rng.choice(list(string.ascii_letters), int(rng.integers(0, 6))))
    if kind == 4:
        return [float(v) for v in rng.choice(_FLOATS + [0.3, 0.06, 0.8], int(rng.integers(0, 5)))]
    if kind == 5:
        return [int(v) for v in rng.integers(-3, 3, int(rng.integers(1, 4)))]
    if kind == 6:
        return [str(v) for v in rng.choice(['left', 'right', 'top', 'x', ''],
                                           int(rng.integers(0, 4)))]
    if kind == 7:
        return [bool(v) for v in rng.random(int(rng.integers(1, 3))) < 0.5]
    return [0.30 + float(rng.normal(0, 0.01)), float(rng.normal(0, 0.1)), 0.8]


def _parameter_request(rng, names):
    request = SetParameters.Request()
    for _ in range(int(rng.integers(1, 4))):
        name = str(rng.choice(names + ['no_such_parameter', 'cameras.ghost.position']))
        request.parameters.append(Parameter(name, value=_random_value(rng)).to_parameter_msg())
    return request


def test_the_node_survives_10000_random_malformed_inputs(tmp_path):
    rng = np.random.default_rng(SEED)
    h = Harness()
    try:
        node = h.node
        callbacks = {sub.topic_name.lstrip('/'): sub.callback for sub in node.subscriptions}
        serve = next(s.callback for s in node.services if s.srv_name.endswith('/set_parameters'))
        names = [n for n in node.declared if not node.describe_parameter(n).read_only]
        original = [node.get_parameter(n) for n in names]
        good_infos = {'left': camera_info(), 'right': camera_info(0.12), 'top': camera_info()}
        for camera, info in good_infos.items():
            callbacks[f'{camera}/camera_info'](info)
        kinds = [k for k, n in COUNTS.items() for _ in range(n)]
        rng.shuffle(kinds)
        refused = 0
        for index, kind in enumerate(kinds):
            if kind == 'keypoint_pairs':
                callbacks['keypoint_pairs'](_keypoint_bytes(rng))
            elif kind == 'reference_observations':
                callbacks['reference_observations'](_observation_message(rng))
            elif kind == 'camera_info':
                camera = str(rng.choice(['left', 'right', 'top']))
                callbacks[f'{camera}/camera_info'](_camera_info(rng) if rng.random() < 0.8
                                                   else good_infos[camera])
            elif kind == 'observation_file':
                path = _observation_file(rng, tmp_path, index)
                result = node.set_parameters([Parameter('reference_observations_file',
                                                        value=path)])[0]
                refused += not result.successful
                assert '\n' not in result.reason
            else:
                response = serve(_parameter_request(rng, names), SetParameters.Response())
                refused += sum(not r.successful for r in response.results)
        assert len(kinds) == sum(COUNTS.values()) == 10_000
        counts = node.counts()
        assert counts.get('dropped.internal_error', 0) == 0, counts
        assert counts['dropped.bad_camera_info'] > COUNTS['camera_info'] // 5, counts
        assert refused > len(kinds) // 10, refused
        assert sum(v for k, v in counts.items() if k.startswith('dropped.')) > len(kinds) // 4

        # Back to the configured rig: the node triangulates exactly as (18) does.
        result = node.set_parameters_atomically(original)
        assert result.successful, result.reason
        for camera, info in good_infos.items():
            callbacks[f'{camera}/camera_info'](info)
        assert node.pairs.pair is not None, node.pairs.rig_status
        truth = scene(300, np.random.default_rng(1))
        uv_left = pixels(truth, LEFT).astype(np.float32)
        uv_right = pixels(truth, RIGHT).astype(np.float32)
        stamp_ns = 4_000_000_000_123
        h.wait_for_subscribers(h.pairs_pub)
        h.pairs_pub.publish(keypoint_cloud(uv_left, uv_right, stamp_ns=stamp_ns))
        assert h.wait_for(lambda: any(m.header.stamp.sec == 4000 for m in h.received))
        [out] = [m for m in h.received if m.header.stamp.sec == 4000]
        got = np.frombuffer(out.data, dtype=np.float32).reshape(-1, 5)
        expected = np.empty((300, 3), dtype=np.float32)
        triangulate(node.pairs.pair.rig, uv_left, uv_right, principal_point_1=(640.0, 360.0),
                    principal_point_2=(640.0, 360.0), out=expected)
        np.testing.assert_array_equal(got[:, :3], expected)
        assert isinstance(out, PointCloud2) and CameraInfo is not None
    finally:
        h.close()


# Magnitudes up to the float64 limit (1.8e308 is beyond it: inf), subnormals
# and mixed-sign extremes, for every float and float-array parameter.
_EXTREMES = [1.8e308, -1.8e308, 1.7e308, -1.7e308, 1e308, -1e308, 1e200, 1e-300, 5e-324,
             -5e-324, 2.2e-308, 1e-310, 0.0, -0.0]
_EXTREME_VECTORS = [
    [1e308, 1e308, 1e308], [0.0, -1e308, -1e308], [1e308, -1e308, 5e-324],
    [1.7e308, 0.0, 0.0], [-1.7e308, 1.7e308, 0.0], [5e-324, 5e-324, 5e-324],
    [1e-310, 0.0, 0.0], [0.0, 5e-324, 0.0], [1e-200, -1e-200, 0.0], [1e200, 1e200, 0.0],
    [0.30, 1e308, 0.80], [0.30, -1e154, 0.80], [1e154, 1e154, 1e154]]


def _extreme_values(spec):
    if spec.kind == 'double':
        return _EXTREMES
    size = 2 if 'principal_point' in spec.name else 3
    return [vector[:size] for vector in _EXTREME_VECTORS] + [
        [value] * size for value in (1.8e308, 5e-324, 1e308)] + [
        [value, -value][:size] + [0.0] * (size - 2) for value in (1.7e308, 1e-310)]


def _float_parameters(node):
    from stereo_normal_ros.ros.triangulation_config import PARAMETERS

    specs = {spec.name: spec for spec in PARAMETERS}
    found = []
    for name in node.declared:
        if node.describe_parameter(name).read_only:
            continue
        template = name
        if name.startswith('cameras.'):
            template = 'cameras.{camera}.' + name.split('.', 2)[2]
        spec = specs[template]
        if spec.kind in ('double', 'double_array'):
            found.append((name, spec))
    return found


class _Probe:
    """A node of its own context, fed by hand: camera info, one frame, the answer."""

    _defaults = None

    def __init__(self, overrides=None, context=None):
        import rclpy
        from ros_harness import CONFIG
        from stereo_normal_ros.ros.parameter_file import flat_parameters, load_node_parameters
        from stereo_normal_ros.ros.triangulation_node import NODE_NAME, TriangulationNode

        if _Probe._defaults is None:    # read the file once
            _Probe._defaults = flat_parameters(load_node_parameters(CONFIG, NODE_NAME))
        values = {**_Probe._defaults, **(overrides or {})}

        self.own_context = context is None
        self.context = rclpy.Context() if context is None else context
        if self.own_context:
            rclpy.init(context=self.context)
        self.node = TriangulationNode(context=self.context, warm_up_kernel=False,
                                      parameter_overrides=[Parameter(k, value=v)
                                                           for k, v in values.items()])
        self.callbacks = {s.topic_name.lstrip('/'): s.callback for s in self.node.subscriptions}
        self.published = []
        self.node.pairs._publish = self.published.append

    def camera_info(self):
        for camera, tx in (('left', 0.0), ('right', 0.12), ('top', 0.0)):
            self.callbacks[f'{camera}/camera_info'](camera_info(tx))

    def answer(self, frame):
        del self.published[:]
        self.callbacks['keypoint_pairs'](frame)
        return self.published[0] if self.published else None

    def close(self):
        import rclpy
        self.node.destroy_node()
        if self.own_context:
            rclpy.try_shutdown(context=self.context)


def _records(data):
    from rclpy.serialization import deserialize_message
    msg = deserialize_message(data, PointCloud2)
    return np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, 5)


def test_every_float_parameter_at_its_extremes_is_refused_or_gives_finite_output():
    truth = scene(50, np.random.default_rng(5))
    frame = serialize_message(keypoint_cloud(pixels(truth, LEFT), pixels(truth, RIGHT),
                                             stamp_ns=7_000_000_000))
    tried = accepted = 0
    fresh_answers = {}
    for camera_info_first in (True, False):
        probe = _Probe()
        try:
            for name, spec in _float_parameters(probe.node):
                original = probe.node.get_parameter(name)
                for value in _extreme_values(spec):
                    probe.camera_info() if camera_info_first else None
                    result = probe.node.set_parameters([Parameter(name, value=value)])[0]
                    tried += 1
                    if not result.successful:
                        assert result.reason, (name, value)
                        continue
                    accepted += 1
                    probe.camera_info()
                    got = probe.answer(frame)
                    key = (name, repr(value))
                    if key not in fresh_answers:
                        fresh = _Probe({name: value}, probe.context)
                        try:
                            fresh.camera_info()
                            fresh_answers[key] = fresh.answer(frame)
                        finally:
                            fresh.close()
                    expected = fresh_answers[key]
                    assert (got is None) == (expected is None), (name, value)
                    if got is None:
                        # Only camera info's focal length shows the overflow:
                        # then the rig is invalid, said on /diagnostics, in both.
                        assert probe.node.pairs.rig_status.startswith('rig invalid'), \
                            (name, value, probe.node.pairs.rig_status)
                    else:
                        records = _records(got)
                        numbers = records[~np.isnan(records)]
                        assert np.all(np.isfinite(numbers)), (name, value)
                        assert got == expected, (name, value)
                    assert probe.node.set_parameters([original])[0].successful
            counts = probe.node.counts()
            assert counts.get('dropped.internal_error', 0) == 0, counts
        finally:
            probe.close()
    assert tried > 400 and 0 < accepted < tried, (tried, accepted, len(fresh_answers))


def test_the_reported_overflows_are_refused_with_their_reason():
    for camera_info_first in (True, False):
        probe = _Probe()
        try:
            if camera_info_first:
                probe.camera_info()
            for value in ([1e308, 1e308, 1e308], [0.0, -1e308, -1e308]):
                result = probe.node.set_parameters([Parameter('image_x_axis', value=value)])[0]
                assert not result.successful
                assert 'image_x_axis' in result.reason and 'overflows' in result.reason
        finally:
            probe.close()
