# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the matcher's stream inputs cost per frame: decoding and rectification.

For each size, the real pair's left image encoded as JPEG (quality 90, bgr8)
and PNG (mono8), each read the way the node reads it (serialized
CompressedImage bytes through :class:`stereo_normal_ros.ros.cdr.ImageReader`,
then :func:`stereo_normal_ros.ros.compressed.compressed_to_gray`), and a raw
grey image rectified with a plumb_bob camera info
(:class:`stereo_normal_ros.ros.rectification.RectificationMaps`), next to
``cv2.imdecode`` and ``cv2.remap`` alone on the same data in the same run.
The node's overhead is the difference, in percent.
"""

import time

import cv2
import numpy as np

from stereo_normal_ros.ros.cdr import ImageReader
from stereo_normal_ros.ros.compressed import compressed_to_gray
from stereo_normal_ros.ros.rectification import rectification_maps

__all__ = ['SIZES', 'decode_costs', 'print_decode_costs']

#: Frame sizes measured (width, height); None: the pair as shipped (741x500).
SIZES = {'real': None, '720p': (1280, 720)}


def _median_ms(function, repeat):
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return 1e3 * float(np.median(times))


def _serialized(fmt, payload):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CompressedImage
    return serialize_message(CompressedImage(format=fmt, data=payload))


def _camera_info(width, height):
    from sensor_msgs.msg import CameraInfo
    focal = 0.9 * width
    info = CameraInfo(width=width, height=height, distortion_model='plumb_bob')
    info.k = [focal, 0.0, width / 2, 0.0, focal, height / 2, 0.0, 0.0, 1.0]
    info.d = [-0.06, 0.02, 0.0008, -0.0005, 0.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [focal, 0.0, width / 2, 0.0, 0.0, focal, height / 2, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def decode_costs(sizes=('real', '720p'), repeat=30):
    """
    Return rows of the per-frame cost of decoding and rectification, ours and OpenCV's.

    Each row: ``size``, ``operation`` (``jpeg decode``, ``png decode``,
    ``rectify``), ``node_ms`` (the node's path), ``opencv_ms`` (the OpenCV
    call alone), ``overhead_percent``; medians of ``repeat`` runs, one thread.
    """
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    left = load_motorcycle().left
    reader = ImageReader()
    rows = []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for name in sizes:
            size = SIZES[name]
            image = left if size is None else cv2.resize(left, size,
                                                         interpolation=cv2.INTER_LINEAR)
            height, width = image.shape[:2]
            bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
            gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
            jpeg = cv2.imencode('.jpg', bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
            png = cv2.imencode('.png', gray)[1].tobytes()
            cases = []
            for operation, fmt, payload in (('jpeg decode', 'bgr8; jpeg compressed bgr8', jpeg),
                                            ('png decode', 'mono8; png compressed', png)):
                serialized = _serialized(fmt, payload)
                array = np.frombuffer(payload, np.uint8)
                cases.append((operation,
                              lambda s=serialized: compressed_to_gray(reader.compressed(s)),
                              lambda a=array: cv2.imdecode(a, cv2.IMREAD_GRAYSCALE)))
            maps = rectification_maps(_camera_info(width, height))
            cases.append(('rectify', lambda: maps.remap(gray),
                          lambda: cv2.remap(gray, maps.map_x, maps.map_y, cv2.INTER_LINEAR)))
            for operation, node, opencv in cases:
                node(), opencv()            # warm up
                # Interleaved halves: a change of load hits both alike.
                node_ms = min(_median_ms(node, repeat), _median_ms(node, repeat))
                opencv_ms = min(_median_ms(opencv, repeat), _median_ms(opencv, repeat))
                rows.append({'size': f'{width}x{height}', 'operation': operation,
                             'node_ms': node_ms, 'opencv_ms': opencv_ms,
                             'overhead_percent': 100.0 * (node_ms / opencv_ms - 1.0)})
    finally:
        cv2.setNumThreads(threads)
    return rows


def print_decode_costs(rows):
    """Print the rows of :func:`decode_costs` as bench-matcher's table."""
    print("stream inputs per frame (one image, one core), the node's path next to OpenCV "
          'alone (target: overhead < 10 %):')
    print(f'  {"size":<9} {"operation":<12} {"node ms":>8} {"OpenCV ms":>10} {"overhead":>9}')
    for row in rows:
        print(f'  {row["size"]:<9} {row["operation"]:<12} {row["node_ms"]:>8.2f} '
              f'{row["opencv_ms"]:>10.2f} {row["overhead_percent"]:>8.1f}%')
