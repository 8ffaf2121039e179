# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Benchmark of the matcher: ``python -m stereo_normal_ros bench-matcher``.

Three measurements, on the Middlebury Motorcycle pair at its size (741 x 500)
and resized to 1280 x 720:

- The matcher against the dense peers as stereo_image_proc runs them
  (:mod:`stereo_normal_ros.tools.stereo_peers`: StereoBM and StereoSGBM,
  ``reprojectImageTo3D`` included), timed in interleaved rounds on the same
  frames and one core (:mod:`stereo_normal_ros.tools.matcher_rounds`: the
  row search, BM, SGBM, the matcher's other variants, then again), all with
  the same disparity range: stereo_image_proc's, the smallest multiple of
  16 covering the truth scaled to the size (64 px at 741 x 500, 112 px at
  1280 x 720; the matcher's ``max_disparity_px``, BM's ``numDisparities``).
  A frame is both images converted from their sensor_msgs/Image (rgb8) to
  grey and the method's work; for the matcher detection, bucketing,
  descriptors, matching and refinement, as the node does it. Per method:
  the median and fastest frame, the matches or points and their accuracy
  (within 1 px of the ground truth, median depth error of those); for the
  matcher the per-stage breakdown (:data:`STAGES`: grey conversion,
  detection, bucketing, descriptors or census, candidates, distances or
  correlations, ratio test and cross-check, refinement); per peer its time
  over the matcher's as the ratio of the medians and as the median of the
  per-round ratios (the figure the targets are judged by), and the load
  average before and after the rounds.
- What the node's stream inputs cost: decoding and rectification
  (:mod:`stereo_normal_ros.tools.bench_decode`).
- Latency image-in to points-out through the two-process and the
  single-process pipelines, against the in-process compute of the same
  frames at the same rate, and back to back
  (:mod:`stereo_normal_ros.tools.bench_pipeline`): images published
  at ``--rate`` Hz, the launch files' default transports (the shipped Fast
  DDS profile) in every process, the same disparity range.
"""

import json
import os
import sys

import cv2
import numpy as np

from stereo_normal_ros.tools.arguments import positive_float, positive_int
from stereo_normal_ros.tools.bench_decode import decode_command, decode_costs, print_decode_costs
from stereo_normal_ros.tools.machine import machine_facts, machine_line
from stereo_normal_ros.tools.matcher_rounds import (
    DEFAULT_VARIANT, disparity_range_at, images, interleaved_rounds, SGBM_ROUNDS, SIZES,
    STAGES)

__all__ = ['STAGES', 'register', 'run']

_FRAME_TARGET_FPS = 30.0
# StereoBM's time over the matcher's that the matcher aims at, per size.
_BM_RATIO_TARGET = {'741x500': 2.5, '1280x720': 6.0}


def register(subparsers):
    """Add the ``bench-matcher`` command to a sub-parser collection."""
    parser = subparsers.add_parser(
        'bench-matcher', help='the matcher against StereoBM/SGBM, and image-to-points latency',
        description='Time the stereo matcher and the StereoBM and StereoSGBM of stereo_image_proc '
                    'in interleaved rounds on the same frames, one core each, with the same '
                    'disparity range, on the real pair and at 1280x720; and the '
                    'image-to-points latency through both nodes over localhost DDS.')
    parser.add_argument('--sizes', nargs='+', choices=sorted(SIZES), default=['real', '720p'],
                        help='image sizes (default: real 720p)')
    parser.add_argument('--repeat', type=positive_int, default=30,
                        help='interleaved rounds timed (default: 30; StereoSGBM in at most '
                             f'{SGBM_ROUNDS} of them)')
    parser.add_argument('--frames', type=positive_int, default=100,
                        help='frames sent through the nodes for the latency (default: 100)')
    parser.add_argument('--no-latency', action='store_true',
                        help='only the matcher and its peers (no nodes)')
    parser.add_argument('--encoding', choices=('rgb8', 'mono8'), default='rgb8',
                        help='image encoding of the latency run (default: rgb8)')
    parser.add_argument('--rate', type=positive_float, default=30.0,
                        help='camera rate of the latency runs, Hz (default: 30)')
    parser.add_argument('--fastdds-profile', default=None,
                        help='Fast DDS XML profile for every process of the latency run '
                             '(default: config/fastdds_large_images.xml, as the launch files; '
                             'an empty string: none)')
    parser.add_argument('--json', action='store_true', help='print the figures as JSON')
    parser.add_argument('--only', choices=('decode',), default=None,
                        help='run one part alone: decode = the decoding and rectification '
                             'costs next to OpenCV alone (4 x --repeat interleaved rounds '
                             'per row; 15-20 s at the default)')
    parser.set_defaults(func=_command)


def run(sizes=('real', '720p'), repeat=30, frames=100, with_latency=True, encoding='rgb8',
        rate_hz=30.0):
    """
    Run the benchmark; return its figures.

    Returns
    -------
    dict
        ``frame_rate``, ``peers`` and ``ratios`` (rows of every size, as
        :func:`~stereo_normal_ros.tools.matcher_rounds.interleaved_rounds`,
        each ratio with its ``target_ratio`` or None), ``rounds`` (per size:
        its disparity range and load average before and after), ``decode``,
        and with the latency ``compute``, ``latency`` and ``pipeline_ratios``.

    """
    result = {'frame_rate': [], 'peers': [], 'ratios': [], 'rounds': [], 'latency': []}
    for size in sizes:
        rounds = interleaved_rounds(size, repeat)
        result['frame_rate'] += rounds['frame_rate']
        result['peers'] += rounds['peers']
        for row in rounds['ratios']:
            row['target_ratio'] = _BM_RATIO_TARGET.get(row['size']) \
                if row['peer'] == 'StereoBM' else None
            result['ratios'].append(row)
        result['rounds'].append({'size': rounds['size'], 'rounds': repeat,
                                 'disparities': rounds['disparities'],
                                 'load_average': rounds['load_average']})
    result['decode'] = decode_costs(sizes, repeat)
    if with_latency:
        from stereo_normal_ros.tools import bench_pipeline
        frame_sets = []
        for size in sizes:
            left, right, calibration = images(SIZES[size])
            frame_sets.append((left, right, calibration,
                               {'max_disparity_px': float(disparity_range_at(SIZES[size]))}))
        result.update(bench_pipeline.run(frame_sets, frames, rate_hz, encoding))
    return result


def target_met(row) -> bool:
    """Return whether a ratio row meets its target: speed (per-round median) and accuracy."""
    return row['per_round_ratio'] >= row['target_ratio'] \
        and row['correct_points_difference'] >= -1.0 and row['depth_error_ratio'] <= 1.0


def _command(args):
    if args.only == 'decode':
        return decode_command(args)
    from stereo_normal_ros.tools.ros_env import default_dds_profile, use_dds_profile
    # Read by Fast DDS when this process and the nodes create their participants.
    use_dds_profile(default_dds_profile() if args.fastdds_profile is None
                    else args.fastdds_profile)
    from stereo_normal_ros.tools.real_pipeline import PipelineError
    try:
        result = run(args.sizes, args.repeat, args.frames, not args.no_latency, args.encoding,
                     args.rate)
    except PipelineError as exc:
        print(f'bench-matcher FAILED: {exc}', file=sys.stderr)
        return 1
    finally:
        use_dds_profile(None)
    result['load_average'] = list(os.getloadavg())
    result['machine_facts'] = machine_facts()
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print_report(result, args.repeat)
    if result['latency']:
        from stereo_normal_ros.tools.bench_pipeline import print_report as print_latency
        print_latency(result, args.rate, args.encoding)
    return 0


def _load_text(load):
    return 'n/a' if load is None else ' '.join(f'{value:.2f}' for value in load)


def print_report(result, repeat):
    """Print the matcher's and the peers' figures of :func:`run` (machine facts included)."""
    print(f'bench-matcher: {machine_line(result["machine_facts"])} (at the end); Middlebury '
          f'Motorcycle pair (and resized), numpy {np.__version__}, OpenCV {cv2.__version__}')
    print(f'interleaved rounds on the same frames, one core each (cv2.setNumThreads(1)): a '
          f'round times the row search, StereoBM, StereoSGBM (in at most {SGBM_ROUNDS} '
          f'rounds), the other variants; {repeat} rounds after one warm-up; every method '
          f'searches the same disparity range, that of stereo_image_proc (the smallest '
          f'multiple of 16 covering the scaled truth):')
    for row in result['rounds']:
        print(f'  {row["size"]:<9} range 0..{row["disparities"]} px, load average '
              f'{_load_text(row["load_average"]["before"])} before, '
              f'{_load_text(row["load_average"]["after"])} after')
    print('matcher, median ms per frame (a frame = both rgb8 images to grey, detect, match, '
          'refine):')
    print(f'  {"size":<9} {"variant":<27} {"ms/frame":>9} {"frames/s":>9} {"best ms":>8} '
          f'{"features":>9} {"matches":>8}')
    for row in result['frame_rate']:
        print(f'  {row["size"]:<9} {row["variant"]:<27} {row["median_ms"]:>9.2f} '
              f'{row["frames_per_s"]:>9.1f} {row["best_ms"]:>8.2f} {row["features"]:>9} '
              f'{row["matches"]:>8}')
    print(f'  {"":<9} {"":<27} {"judged":>9} {"correct %":>9} {"depth err %":>11}')
    for row in result['frame_rate']:
        print(f'  {row["size"]:<9} {row["variant"]:<27} {row["judged"]:>9} '
              f'{row["correct_percent"]:>9.1f} {row["median_depth_error_percent"]:>11.3f}')
    print(f'per-stage breakdown, median ms per frame ({", ".join(STAGES)}):')
    print(f'  {"size":<9} {"variant":<27} ' + ' '.join(f'{k[:9]:>9}' for k in STAGES))
    for row in result['frame_rate']:
        print(f'  {row["size"]:<9} {row["variant"]:<27} '
              + ' '.join(f'{row["stages_ms"][k]:>9.2f}' for k in STAGES))
    print('dense peers as stereo_image_proc runs them (disparity and reprojectImageTo3D), '
          'correct = within 1 px of the ground truth:')
    print(f'  {"size":<9} {"peer":<11} {"range":>5} {"frames":>6} {"ms/frame":>9} '
          f'{"best ms":>8} {"points":>8} {"judged":>8} {"correct %":>9} {"depth err %":>11}')
    for row in result['peers']:
        print(f'  {row["size"]:<9} {row["peer"]:<11} {row["disparities"]:>5} '
              f'{row["frames"]:>6} {row["median_ms"]:>9.2f} {row["best_ms"]:>8.2f} '
              f'{row["points"]:>8} {row["judged"]:>8} {row["correct_percent"]:>9.1f} '
              f'{row["median_depth_error_percent"]:>11.3f}')
    print(f'peer / matcher ({DEFAULT_VARIANT}), time: median of the per-round ratios '
          f'[lowest..highest], and ratio of the medians:')
    for row in result['ratios']:
        low, high = row['per_round_ratio_range']
        print(f'  {row["size"]:<9} {row["peer"]:<11} {row["per_round_ratio"]:.2f}x '
              f'[{low:.2f}..{high:.2f}] over {row["rounds"]} rounds, '
              f'{row["peer_over_matcher"]:.2f}x; the matcher\'s correct share '
              f'{row["correct_points_difference"]:+.1f} points, its depth error '
              f'{row["depth_error_ratio"]:.2f}x theirs')
        if row['target_ratio'] is not None:
            print(f'  {row["size"]:<9} target >= {row["target_ratio"]:g}x StereoBM\'s speed '
                  f'(per-round median), correct share >= theirs - 1 point, depth error <= '
                  f'theirs: {"meets" if target_met(row) else "misses"} it')
    for row in result['frame_rate']:
        if row['size'] == '1280x720' and row['variant'] == DEFAULT_VARIANT:
            verdict = 'meets' if row['frames_per_s'] >= _FRAME_TARGET_FPS else 'misses'
            print(f'  target >= {_FRAME_TARGET_FPS:g} frames/s at 1280x720: {verdict} it '
                  f'({row["frames_per_s"]:.1f})')
    print_decode_costs(result['decode'])
