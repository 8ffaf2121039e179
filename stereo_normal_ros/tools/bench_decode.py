# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the matcher's stream inputs cost per frame: decoding and rectification.

For each size, four jobs, each done the node's way and by the bare OpenCV
call that gives the same image (checked pixel for pixel before timing):

- ``jpeg decode``: the real pair's left image as JPEG (quality 90, bgr8),
  serialized as a CompressedImage, read by
  :class:`stereo_normal_ros.ros.cdr.ImageReader` and
  :func:`stereo_normal_ros.ros.compressed.compressed_to_gray`; the peer is
  ``cv2.imdecode(payload, IMREAD_GRAYSCALE)`` on the JPEG bytes.
- ``png decode``: the same for a mono8 PNG; the peer is
  ``cv2.imdecode(payload, IMREAD_GRAYSCALE | IMREAD_ANYDEPTH)``, the node's flags.
- ``rgb8 to grey``: a raw rgb8 Image read by ``ImageReader.image`` and
  :func:`stereo_normal_ros.ros.images.image_to_gray`; the peer is
  ``cv2.cvtColor(pixels, COLOR_RGB2GRAY)`` on a numpy array.
- ``rectify``: a raw grey image rectified with a plumb_bob camera info, as
  the node does per frame: :meth:`.Rectifier.update` with the frame's camera
  info (the maps are cached: a cache check) and
  :meth:`.RectificationMaps.remap`; the peer is ``cv2.remap`` with the
  same precomputed float maps, ``INTER_LINEAR``, ``BORDER_CONSTANT``.

The two run interleaved on the same data, one thread
(``cv2.setNumThreads(1)``): in each round node, peer, peer, node (the next
round peer, node, node, peer), each side's time the shorter of its two, so a
change of load hits both alike and a preempted call is dropped. A row
reports each side's median time, the overhead as the median of the per-round
ratios node / peer minus 1, their interquartile range and a bootstrap 95 %
interval of that median; the target is an overhead under
:data:`TARGET_PERCENT`.
"""

import os
import time

import cv2
import numpy as np

from stereo_normal_ros.ros.cdr import ImageReader
from stereo_normal_ros.ros.compressed import compressed_to_gray
from stereo_normal_ros.ros.rectification import Rectifier

__all__ = ['OPERATIONS', 'ROUNDS_PER_REPEAT', 'SIZES', 'TARGET_PERCENT', 'decode_command',
           'decode_costs', 'overhead', 'print_decode_costs']

#: Frame sizes measured (width, height); None: the pair as shipped (741x500).
SIZES = {'real': None, '720p': (1280, 720)}
#: The node's overhead on top of OpenCV alone it should stay under, percent.
TARGET_PERCENT = 10.0
#: Interleaved rounds per row for each frame of bench-matcher's ``--repeat``.
ROUNDS_PER_REPEAT = 4
#: The jobs, in the order of the rows.
OPERATIONS = ('jpeg decode', 'png decode', 'rgb8 to grey', 'rectify')
_BOOTSTRAP = 2000


def _serialized(message):
    from rclpy.serialization import serialize_message
    return serialize_message(message)


def _compressed(fmt, payload):
    from sensor_msgs.msg import CompressedImage
    return _serialized(CompressedImage(format=fmt, data=payload))


def _camera_info(width, height):
    from sensor_msgs.msg import CameraInfo
    focal = 0.9 * width
    info = CameraInfo(width=width, height=height, distortion_model='plumb_bob')
    info.k = [focal, 0.0, width / 2, 0.0, focal, height / 2, 0.0, 0.0, 1.0]
    info.d = [-0.06, 0.02, 0.0008, -0.0005, 0.0]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [focal, 0.0, width / 2, 0.0, 0.0, focal, height / 2, 0.0, 0.0, 0.0, 1.0, 0.0]
    return info


def _cases(image):
    """Return (operation, node path, peer call, node callable, peer callable) per job."""
    from stereo_normal_ros.ros.images import array_to_image, image_to_gray
    reader = ImageReader()
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    jpeg = np.frombuffer(cv2.imencode('.jpg', bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], np.uint8)
    png = np.frombuffer(cv2.imencode('.png', gray)[1], np.uint8)
    jpeg_msg = _compressed('bgr8; jpeg compressed bgr8', jpeg.tobytes())
    png_msg = _compressed('mono8; png compressed', png.tobytes())
    rgb_msg = _serialized(array_to_image(image, 'rgb8'))
    rgb = np.ascontiguousarray(image)
    info = _camera_info(gray.shape[1], gray.shape[0])
    rectifier = Rectifier()
    rectifier.update(info)
    maps = rectifier.maps

    def rectify():
        rectifier.update(info)      # every frame comes with its camera info
        return rectifier.maps.remap(gray)

    png_flags = cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH
    return (
        ('jpeg decode', 'ImageReader.compressed + compressed_to_gray (bgr8 JPEG)',
         'cv2.imdecode(payload, IMREAD_GRAYSCALE)',
         lambda: compressed_to_gray(reader.compressed(jpeg_msg)),
         lambda: cv2.imdecode(jpeg, cv2.IMREAD_GRAYSCALE)),
        ('png decode', 'ImageReader.compressed + compressed_to_gray (mono8 PNG)',
         'cv2.imdecode(payload, IMREAD_GRAYSCALE | IMREAD_ANYDEPTH)',
         lambda: compressed_to_gray(reader.compressed(png_msg)),
         lambda: cv2.imdecode(png, png_flags)),
        ('rgb8 to grey', 'ImageReader.image + image_to_gray (raw rgb8 Image)',
         'cv2.cvtColor(pixels, COLOR_RGB2GRAY)',
         lambda: image_to_gray(reader.image(rgb_msg)),
         lambda: cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)),
        ('rectify', 'Rectifier.update(camera info) + RectificationMaps.remap (cached maps)',
         'cv2.remap(image, map_x, map_y, INTER_LINEAR, BORDER_CONSTANT), same float maps',
         rectify,
         lambda: cv2.remap(gray, maps.map_x, maps.map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT)),
    )


def _interleaved(node, peer, rounds):
    """Return per-round seconds (node, peer): node peer peer node, then peer node node peer."""
    clock = time.perf_counter
    node_s = np.empty(rounds)
    peer_s = np.empty(rounds)
    for index in range(rounds):
        first, second = (node, peer) if index % 2 == 0 else (peer, node)
        t0 = clock()
        first()
        t1 = clock()
        second()
        t2 = clock()
        second()
        t3 = clock()
        first()
        t4 = clock()
        first_s, second_s = min(t1 - t0, t4 - t3), min(t2 - t1, t3 - t2)
        node_s[index], peer_s[index] = (first_s, second_s) if index % 2 == 0 \
            else (second_s, first_s)
    return node_s, peer_s


def overhead(node_s, peer_s, seed=0):
    """
    Return the node's overhead over its peer from per-round times, in percent.

    Parameters
    ----------
    node_s, peer_s : array_like
        Seconds per round, the node's path and the peer's, same rounds.
    seed : int
        Seed of the bootstrap.

    Returns
    -------
    dict
        ``overhead_percent`` (median of node / peer per round, minus 1),
        ``overhead_iqr_percent`` ([25th, 75th] percentile of those ratios,
        minus 1) and ``overhead_ci95_percent`` (bootstrap 95 % interval of
        the median), all times 100.

    """
    ratios = np.asarray(node_s, float) / np.asarray(peer_s, float)
    rng = np.random.default_rng(seed)
    samples = ratios[rng.integers(0, ratios.size, (_BOOTSTRAP, ratios.size))]
    medians = np.median(samples, axis=1)

    def percent(values):
        return [round(100.0 * (float(value) - 1.0), 2) for value in values]

    return {'overhead_percent': percent([np.median(ratios)])[0],
            'overhead_iqr_percent': percent(np.percentile(ratios, [25, 75])),
            'overhead_ci95_percent': percent(np.percentile(medians, [2.5, 97.5]))}


def decode_costs(sizes=('real', '720p'), repeat=30):
    """
    Return rows of the per-frame cost of decoding and rectification, the node's and OpenCV's.

    Parameters
    ----------
    sizes : sequence of str
        Keys of :data:`SIZES`.
    repeat : int
        bench-matcher's ``--repeat``: each row runs ``ROUNDS_PER_REPEAT *
        repeat`` interleaved rounds (120 for the default 30).

    Returns
    -------
    list of dict
        One per size and job of :data:`OPERATIONS`: ``size``, ``operation``,
        ``node_path`` and ``peer`` (what each side runs), ``same_output``
        (both gave the same image), ``rounds``, ``node_ms`` and
        ``opencv_ms`` (medians of the per-round times), the fields of
        :func:`overhead`, ``target_percent``, ``meets_target`` (the median
        overhead under the target) and ``load_1min`` (when the row started).

    """
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    left = load_motorcycle().left
    rounds = max(3, ROUNDS_PER_REPEAT * int(repeat))
    rows = []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for name in sizes:
            size = SIZES[name]
            image = left if size is None else cv2.resize(left, size,
                                                         interpolation=cv2.INTER_LINEAR)
            height, width = image.shape[:2]
            for operation, node_path, peer_call, node, peer in _cases(image):
                # The same job: the same grey image, pixel for pixel.
                node_image, peer_image = node(), peer()
                same = bool(node_image.dtype == peer_image.dtype
                            and np.array_equal(node_image, peer_image))
                for _ in range(3):          # warm up caches and allocators
                    node(), peer()
                load = round(os.getloadavg()[0], 2)
                node_s, peer_s = _interleaved(node, peer, rounds)
                rows.append({'size': f'{width}x{height}', 'operation': operation,
                             'node_path': node_path, 'peer': peer_call, 'same_output': same,
                             'rounds': rounds,
                             'node_ms': round(1e3 * float(np.median(node_s)), 4),
                             'opencv_ms': round(1e3 * float(np.median(peer_s)), 4),
                             **overhead(node_s, peer_s),
                             'target_percent': TARGET_PERCENT, 'load_1min': load})
                rows[-1]['meets_target'] = rows[-1]['overhead_percent'] < TARGET_PERCENT
    finally:
        cv2.setNumThreads(threads)
    return rows


def print_decode_costs(rows):
    """Print the rows of :func:`decode_costs` as bench-matcher's table."""
    rounds = rows[0]['rounds'] if rows else 0
    print(f"stream inputs per frame (one image, one core), the node's path interleaved with "
          f'OpenCV alone, {rounds} rounds; overhead = median of the per-round ratios - 1 '
          f'(target < {TARGET_PERCENT:g} %):')
    print(f'  {"size":<9} {"operation":<13} {"node ms":>8} {"OpenCV ms":>10} {"overhead":>9} '
          f'{"IQR %":>13} {"95 % CI %":>13} {"load":>5}  target')
    for row in rows:
        iqr = '{:+.1f}..{:+.1f}'.format(*row['overhead_iqr_percent'])
        ci = '{:+.1f}..{:+.1f}'.format(*row['overhead_ci95_percent'])
        verdict = 'meets' if row['meets_target'] else 'MISSES'
        if not row['same_output']:
            verdict += ' (outputs differ!)'
        print(f'  {row["size"]:<9} {row["operation"]:<13} {row["node_ms"]:>8.3f} '
              f'{row["opencv_ms"]:>10.3f} {row["overhead_percent"]:>+8.1f}% {iqr:>13} '
              f'{ci:>13} {row["load_1min"]:>5.2f}  {verdict}')
    print('  node path and its peer (same output image, checked):')
    seen = set()
    for row in rows:
        if row['operation'] not in seen:
            seen.add(row['operation'])
            print(f'    {row["operation"]}: {row["node_path"]}  vs  {row["peer"]}')


def decode_command(args):
    """Run ``bench-matcher --only decode``: the decoding part alone; return the exit code."""
    from stereo_normal_ros.tools.machine import machine_facts, machine_line
    started = machine_facts()
    rows = decode_costs(args.sizes, args.repeat)
    facts = machine_facts()
    if args.json:
        import json
        print(json.dumps({'decode': rows, 'load_average': facts['load_average'],
                          'load_average_at_start': started['load_average'],
                          'machine_facts': facts}, indent=1))
        return 0
    print(f'bench-matcher --only decode: {machine_line(facts)} (at the end; load average '
          f'{" ".join(f"{v:.2f}" for v in started["load_average"] or [])} at the start), '
          f'numpy {np.__version__}, OpenCV {cv2.__version__}')
    print_decode_costs(rows)
    return 0
