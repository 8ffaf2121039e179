# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
The bare rclpy relay bench-node measures the node against.

Runs in a subprocess of its own: ``python -m stereo_normal_ros.tools.bench_relay
--input TOPIC --output TOPIC [--depth N]``. It subscribes a PointCloud2 and
publishes one of the node's output size (20 bytes per pair) with the input's
stamp, with the node's ``main()`` shape and QoS.
"""

import argparse
import array
import sys

from stereo_normal_ros.tools.arguments import positive_int
from stereo_normal_ros.tools.ros_env import spin_until_interrupted


DEFAULT_DEPTH = 10

OUTPUT_BYTES_PER_PAIR = 20
OUTPUT_FIELDS = ('x', 'y', 'z', 'disparity', 'epipolar_error')


def _relay_node(input_topic, output_topic, depth):
    """Return the bare relay node (rclpy must be initialised)."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import PointCloud2, PointField
    from std_msgs.msg import Header

    node = Node('bench_relay')
    # Like the node: the output keeps as many messages as the input.
    publisher = node.create_publisher(PointCloud2, output_topic, QoSProfile(
        depth=depth, reliability=ReliabilityPolicy.RELIABLE))
    fields = [PointField(name=name, offset=4 * k, datatype=PointField.FLOAT32, count=1)
              for k, name in enumerate(OUTPUT_FIELDS)]
    zero = array.array('B', b'\0')

    def relay(msg):
        count = msg.width * msg.height
        out = PointCloud2(check_fields=True)
        out.header = Header(stamp=msg.header.stamp, frame_id='base_link')
        out.height = 1
        out.width = count
        out.fields = fields
        out.is_bigendian = False
        out.point_step = OUTPUT_BYTES_PER_PAIR
        out.row_step = count * OUTPUT_BYTES_PER_PAIR
        out.data = zero * (count * OUTPUT_BYTES_PER_PAIR)
        out.is_dense = True
        publisher.publish(out)

    node.create_subscription(PointCloud2, input_topic, relay, QoSProfile(
        depth=depth, reliability=ReliabilityPolicy.RELIABLE))
    return node


def main(argv=None):
    """Run the relay until SIGINT; shaped like the node's entry point."""
    parser = argparse.ArgumentParser(prog='python -m stereo_normal_ros.tools.bench_relay')
    parser.add_argument('--input', required=True)
    parser.add_argument('--output', required=True)
    parser.add_argument('--depth', type=positive_int, default=DEFAULT_DEPTH)
    args = parser.parse_args(argv)
    return spin_until_interrupted(lambda: _relay_node(args.input, args.output, args.depth))


if __name__ == '__main__':
    sys.exit(main())
