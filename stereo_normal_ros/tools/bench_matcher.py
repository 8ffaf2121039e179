# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Benchmark of the matcher: ``python -m stereo_normal_ros bench-matcher``.

Three measurements, on the Middlebury Motorcycle pair at its size (741 x 500)
and resized to 1280 x 720:

- Frame rate of the matcher alone, in this process on one core
  (``cv2.setNumThreads(1)``): a frame is both images converted from their
  sensor_msgs/Image (rgb8) to grey, detected, bucketed, described, matched
  and refined, as the node does it. Median of ``--repeat`` frames, for the
  default settings (the row search) and for alternatives (ORB at one level
  and with its pyramid of 8 levels, no subpixel refinement); the fastest
  frame too, which other work on a shared machine disturbs least; and the
  per-stage breakdown (:data:`STAGES`: grey conversion, detection,
  bucketing, descriptors or census, candidates, distances or correlations,
  ratio test and cross-check, refinement).
- The dense peers in the same run, as stereo_image_proc runs them
  (:mod:`stereo_normal_ros.tools.stereo_peers`): StereoBM and StereoSGBM on
  the same frames and core, ``reprojectImageTo3D`` included, with the
  smallest multiple of 16 covering the scaled truth as the disparity range;
  their time, points and accuracy (within 1 px of the ground truth, median
  depth error of those) beside the matcher's, and the time ratios.
- Latency image-in to points-out through the two-process and the
  single-process pipelines, against the in-process compute of the same
  frames (:mod:`stereo_normal_ros.tools.bench_pipeline`): images published
  at ``--rate`` Hz, the launch files' default transports (the shipped Fast
  DDS profile) in every process.
"""

import json
import os
import sys
import time

import cv2
import numpy as np

from stereo_normal_ros.tools.arguments import positive_float, positive_int
from stereo_normal_ros.tools.bench_decode import decode_command, decode_costs, print_decode_costs
from stereo_normal_ros.tools.machine import machine_facts, machine_line

_SIZES = {'real': None, '720p': (1280, 720)}
_VARIANTS: tuple[tuple[str, dict], ...] = (
    ('row search (default)', {}),
    ('orb, 1 level', {'detector': 'orb'}),
    ('orb, 8 levels', {'detector': 'orb', 'orb_levels': 8}),
    ('row search, no subpixel', {'subpixel': False}),
)
#: The stages of a frame, in order, as the breakdown names them.
STAGES = ('grey_conversion', 'detection', 'bucketing', 'descriptors', 'candidates',
          'distances', 'ratio_cross_check', 'refinement')
_FRAME_TARGET_FPS = 30.0
# StereoBM's time over the matcher's that the matcher aims at, per size.
_BM_RATIO_TARGET = {'741x500': 2.5, '1280x720': 6.0}
_SGBM_FRAMES = 10


def register(subparsers):
    """Add the ``bench-matcher`` command to a sub-parser collection."""
    parser = subparsers.add_parser(
        'bench-matcher', help='frame rate of the matcher and image-to-points latency',
        description='Time the stereo matcher on one core on the real pair and at 1280x720, '
                    'and the image-to-points latency through both nodes over localhost DDS.')
    parser.add_argument('--sizes', nargs='+', choices=sorted(_SIZES), default=['real', '720p'],
                        help='image sizes (default: real 720p)')
    parser.add_argument('--repeat', type=positive_int, default=30,
                        help='frames timed per matcher variant (default: 30)')
    parser.add_argument('--frames', type=positive_int, default=100,
                        help='frames sent through the nodes for the latency (default: 100)')
    parser.add_argument('--no-latency', action='store_true',
                        help='only the matcher frame rate (no nodes)')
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


def _images(size):
    """Return (left, right, calibration) of the real pair at `size` (None: as shipped)."""
    from stereo_normal_ros.tools.real_pair import Calibration, load_motorcycle
    pair = load_motorcycle()
    if size is None:
        return pair.left, pair.right, pair.calibration
    height, width = pair.left.shape[:2]
    sx, sy = size[0] / width, size[1] / height
    left, right = (cv2.resize(image, size, interpolation=cv2.INTER_LINEAR)
                   for image in (pair.left, pair.right))
    # Stretched images keep the node's square-pixel check happy with one
    # focal length: the points are not the scene's, the timing is the same.
    c = pair.calibration
    calibration = Calibration(
        focal_length_px=c.focal_length_px * sx,
        principal_point_left_px=(c.principal_point_left_px[0] * sx,
                                 c.principal_point_left_px[1] * sy),
        principal_point_right_px=(c.principal_point_right_px[0] * sx,
                                  c.principal_point_right_px[1] * sy),
        baseline_m=c.baseline_m)
    return left, right, calibration


def _max_disparity(width):
    return float(round(80.0 * width / 741.0))


def frame_rate(size_name, repeat):
    """
    Return one row per matcher variant: ms per frame, fps, features, matches, accuracy.

    ``stages_ms`` holds the median ms of each of `STAGES` over the frames
    (each stage's own median: they need not add up to the frame's).
    """
    from stereo_normal_ros.core.matching import MatcherConfig, StereoMatcher
    from stereo_normal_ros.ros.images import array_to_image, image_to_gray
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    from stereo_normal_ros.tools.stereo_peers import judge

    pair = load_motorcycle()
    left, right, _ = _images(_SIZES[size_name])
    messages = [array_to_image(image, 'rgb8') for image in (left, right)]
    width = left.shape[1]
    rows = []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for name, settings in _VARIANTS:
            matcher = StereoMatcher(MatcherConfig(
                max_disparity_px=_max_disparity(width), **settings))
            times, stages = [], []
            for _ in range(repeat + 1):             # the first frame warms up
                start = time.perf_counter()
                gray_left, gray_right = (image_to_gray(msg) for msg in messages)
                stage = {'grey_conversion': time.perf_counter() - start}
                matches = matcher.match(gray_left, gray_right, timings=stage)
                times.append(time.perf_counter() - start)
                stages.append(stage)
            ms = 1e3 * float(np.median(times[1:]))
            breakdown = {name: 1e3 * float(np.median([frame.get(name, 0.0)
                                                      for frame in stages[1:]]))
                         for name in STAGES}
            verdict = judge(pair, matches.uv_a, matches.uv_a[:, 0] - matches.uv_b[:, 0],
                            _SIZES[size_name])
            rows.append({'size': f'{width}x{left.shape[0]}', 'variant': name,
                         'median_ms': ms, 'frames_per_s': 1e3 / ms,
                         'best_ms': 1e3 * float(np.min(times[1:])),
                         'features': int(matches.counts['features_a']),
                         'matches': len(matches), 'judged': verdict.judged,
                         'correct_percent': verdict.correct_percent,
                         'median_depth_error_percent': verdict.median_depth_error_percent,
                         'stages_ms': breakdown})
    finally:
        cv2.setNumThreads(threads)
    return rows


def peers(size_name, repeat):
    """
    Return one row per dense peer (stereo_image_proc's StereoBM and StereoSGBM) at a size.

    A frame is both rgb8 images to grey, the disparity and ``reprojectImageTo3D``,
    on one core; SGBM, several times slower, times at most ``_SGBM_FRAMES`` frames.
    """
    from stereo_normal_ros.ros.images import array_to_image, image_to_gray
    from stereo_normal_ros.tools.real_pair import load_motorcycle
    from stereo_normal_ros.tools.stereo_peers import (
        dense_matcher, dense_result, disparity_range, judge, PEERS, q_matrix, run_dense)

    pair = load_motorcycle()
    size = _SIZES[size_name]
    left, right, calibration = _images(size)
    messages = [array_to_image(image, 'rgb8') for image in (left, right)]
    scale = 1.0 if size is None else size[0] / pair.left.shape[1]
    disparities = disparity_range(float(np.nanmax(pair.disparity_px)) * scale)
    q = q_matrix(calibration.focal_length_px, calibration.principal_point_left_px,
                 calibration.baseline_m, calibration.doffs_px)
    rows = []
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for name in PEERS:
            matcher = dense_matcher(name, disparities)
            frames = repeat if name == 'StereoBM' else min(repeat, _SGBM_FRAMES)
            times = []
            for _ in range(frames + 1):             # the first frame warms up
                start = time.perf_counter()
                gray_left, gray_right = (image_to_gray(msg) for msg in messages)
                disparity16, points = run_dense(matcher, gray_left, gray_right, q)
                times.append(time.perf_counter() - start)
            result = dense_result(disparity16, points)
            verdict = judge(pair, result.uv, result.disparity_px, size)
            ms = 1e3 * float(np.median(times[1:]))
            rows.append({'size': f'{left.shape[1]}x{left.shape[0]}', 'peer': name,
                         'disparities': disparities, 'frames': frames, 'median_ms': ms,
                         'frames_per_s': 1e3 / ms, 'best_ms': 1e3 * float(np.min(times[1:])),
                         'points': result.points, 'judged': verdict.judged,
                         'correct_percent': verdict.correct_percent,
                         'median_depth_error_percent': verdict.median_depth_error_percent})
    finally:
        cv2.setNumThreads(threads)
    return rows


def ratios(result):
    """Return, per size, each peer's median ms over the default matcher's (same run)."""
    ours = {row['size']: row for row in result['frame_rate']
            if row['variant'].endswith('(default)')}
    return [{'size': row['size'], 'peer': row['peer'],
             'peer_over_matcher': row['median_ms'] / ours[row['size']]['median_ms'],
             'correct_points_difference': ours[row['size']]['correct_percent']
             - row['correct_percent'],
             'depth_error_ratio': ours[row['size']]['median_depth_error_percent']
             / row['median_depth_error_percent'],
             'target_ratio': _BM_RATIO_TARGET.get(row['size']) if row['peer'] == 'StereoBM'
             else None}
            for row in result['peers'] if row['size'] in ours]


def run(sizes=('real', '720p'), repeat=30, frames=100, with_latency=True, encoding='rgb8',
        rate_hz=30.0):
    """Run the benchmark; return {'frame_rate': rows, 'latency': rows, ...}."""
    result = {'frame_rate': [], 'peers': [], 'ratios': [], 'latency': []}
    for size in sizes:
        result['frame_rate'] += frame_rate(size, repeat)
        result['peers'] += peers(size, repeat)
    result['ratios'] = ratios(result)
    result['decode'] = decode_costs(sizes, repeat)
    if with_latency:
        from stereo_normal_ros.tools import bench_pipeline
        frame_sets = []
        for size in sizes:
            left, right, calibration = _images(_SIZES[size])
            frame_sets.append((left, right, calibration,
                               {'max_disparity_px': _max_disparity(left.shape[1])}))
        result.update(bench_pipeline.run(frame_sets, frames, rate_hz, encoding))
    return result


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
    print(f'bench-matcher: {machine_line(result["machine_facts"])} (at the end); Middlebury '
          f'Motorcycle pair (and resized), numpy {np.__version__}, OpenCV {cv2.__version__}')
    print(f'matcher frame rate, one core (cv2.setNumThreads(1)), median of {args.repeat} '
          f'frames; a frame = both rgb8 images to grey, detect, match, refine:')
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
    print('dense peers as stereo_image_proc runs them (same frames, one core; disparity and '
          'reprojectImageTo3D), correct = within 1 px of the ground truth:')
    print(f'  {"size":<9} {"peer":<11} {"range":>5} {"ms/frame":>9} {"points":>8} '
          f'{"judged":>8} {"correct %":>9} {"depth err %":>11}')
    for row in result['peers']:
        print(f'  {row["size"]:<9} {row["peer"]:<11} {row["disparities"]:>5} '
              f'{row["median_ms"]:>9.2f} {row["points"]:>8} {row["judged"]:>8} '
              f'{row["correct_percent"]:>9.1f} {row["median_depth_error_percent"]:>11.3f}')
    for row in result['ratios']:
        print(f'  {row["size"]:<9} {row["peer"]} / matcher (default): '
              f'{row["peer_over_matcher"]:.2f}x the time; the matcher\'s correct share '
              f'{row["correct_points_difference"]:+.1f} points, its depth error '
              f'{row["depth_error_ratio"]:.2f}x theirs')
        if row['target_ratio'] is not None:
            met = row['peer_over_matcher'] >= row['target_ratio'] \
                and row['correct_points_difference'] >= -1.0 and row['depth_error_ratio'] <= 1.0
            print(f'  {row["size"]:<9} target >= {row["target_ratio"]:g}x StereoBM\'s speed, '
                  f'correct share >= theirs - 1 point, depth error <= theirs: '
                  f'{"meets" if met else "misses"} it')
    for row in result['frame_rate']:
        if row['size'] == '1280x720' and row['variant'].endswith('(default)'):
            verdict = 'meets' if row['frames_per_s'] >= _FRAME_TARGET_FPS else 'misses'
            print(f'  target >= {_FRAME_TARGET_FPS:g} frames/s at 1280x720: {verdict} it '
                  f'({row["frames_per_s"]:.1f})')
    print_decode_costs(result['decode'])
    if result['latency']:
        from stereo_normal_ros.tools.bench_pipeline import print_report
        print_report(result, args.rate, args.encoding)
    return 0
