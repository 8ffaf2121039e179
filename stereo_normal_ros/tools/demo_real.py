# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
``python -m stereo_normal_ros demo --real``: the full pipeline on a real pair.

Middlebury 2014 Motorcycle (:mod:`stereo_normal_ros.tools.real_pair`): the
matcher and the triangulation node run as subprocesses on localhost DDS,
this process publishes both cameras' calibration and the images, and checks
the points against the ground-truth disparity. It prints a one-screen
summary and writes ``real.png`` (the left image with the matched features
coloured by depth; estimated against ground-truth depth), the parameter
file and both nodes' logs. Exit code 0 when every check passes. Like the
synthetic demo, every step waits for what it needs up to one deadline,
``--timeout`` seconds after the start; a step still waiting then fails the
demo, naming the step and what it waited for.
"""

import math
import time

import numpy as np

from stereo_normal_ros.tools.ros_env import configure_ros_environment

PLOT_NAME = 'real.png'
PARAMETERS_NAME = 'real_pipeline.yaml'

# Checks (see test/ros/test_real_pair.py for why these bounds): at least this
# many correct matches (disparity within 1 px of the truth), a median
# relative depth error of those below 1 %, and at most 10 % wrong matches
# among the valid points that have reliable ground truth.
_CORRECT_PX = 1.0
_MIN_CORRECT = 300
_MAX_MEDIAN_RELATIVE = 0.01
_MAX_WRONG_SHARE = 0.10
_FRAMES = 3


def run(args):
    """Run the real-pair demo with parsed ``demo`` arguments; return the exit code."""
    start = time.monotonic()
    domain = configure_ros_environment()
    from stereo_normal_ros.ros.matcher_node import PAIR_FIELDS
    from stereo_normal_ros.ros.triangulation_node import POINT_FIELDS
    from stereo_normal_ros.tools.real_pair import ground_truth_at, load_motorcycle
    from stereo_normal_ros.tools.real_pipeline import (
        camera_infos, Pipeline, PipelineError, read_fields, write_parameters)

    pair = load_motorcycle()
    output = args.output
    output.mkdir(parents=True, exist_ok=True)
    calibration = pair.calibration
    height, width = pair.disparity_px.shape
    print(f'demo --real: Middlebury 2014 Motorcycle ({width}x{height}, scikit-image copy), '
          f'f {calibration.focal_length_px:.3f} px, baseline {calibration.baseline_m:.6f} m, '
          f'doffs {calibration.doffs_px:.3f} px; ROS_DOMAIN_ID {domain}, localhost only',
          flush=True)
    parameters = write_parameters(output / PARAMETERS_NAME, calibration,
                                  {'max_disparity_px': 80.0})
    pipeline = Pipeline(parameters, output, camera_infos(calibration, width, height),
                        deadline=start + args.timeout,
                        deadline_note=f'demo --timeout {args.timeout:g}')
    failures = []
    try:
        pipeline.step = 'starting the nodes'
        pipeline.wait_ready(timeout_s=None)
        print(f'demo --real: matcher and triangulation node up after '
              f'{time.monotonic() - start:.1f} s', flush=True)
        pipeline.step = 'warming up (a first frame through both nodes)'
        sent = pipeline.warm_up({'left': pair.left, 'right': pair.right},
                                timeout_s=None) + _FRAMES
        latencies = []
        for frame in range(_FRAMES):
            pipeline.step = f'frame {frame + 1} of {_FRAMES}'
            pairs_msg, points_msg, latency = pipeline.send(
                {'left': pair.left, 'right': pair.right}, (frame + 1) * 10 ** 9, timeout_s=None)
            latencies.append(latency)

        def reported():
            # Every set sent was matched, or skipped for a newer one (never behind).
            counts = pipeline.diagnostics.get('stereo_keypoint_matcher', {})
            return int(counts.get('frames_published', '0')) + int(
                counts.get('frames_skipped', '0')) >= sent
        pipeline.step = 'the matcher diagnostics'
        pipeline.spin_until(reported, None, f'the matcher to report {sent} image sets matched '
                            'or skipped (frames_published + frames_skipped on /diagnostics)')
        counts = pipeline.diagnostics['stereo_keypoint_matcher']
    except PipelineError as exc:
        print(f'demo FAILED: {exc}', flush=True)
        failures.append(str(exc).splitlines()[0])
        pairs_msg = points_msg = None
    finally:
        failures += [f'{problem}' for problem in pipeline.close()]
    if pairs_msg is None:
        print(f'summary: FAILED after {time.monotonic() - start:.1f} s: {failures[0]}')
        return 1
    columns = read_fields(pairs_msg, PAIR_FIELDS)
    points = read_fields(points_msg, POINT_FIELDS)
    uv_left, uv_right = columns[:, 0:2], columns[:, 2:4]
    truth = ground_truth_at(pair, uv_left)
    valid = np.all(np.isfinite(points[:, :3]), axis=1)
    judged = valid & np.isfinite(truth)
    error_px = uv_left[:, 0] - uv_right[:, 0] - truth
    correct = judged & (np.abs(error_px) <= _CORRECT_PX)
    wrong = judged & ~correct
    depth_truth = calibration.depth_m(truth)
    with np.errstate(invalid='ignore'):
        relative = np.abs(points[:, 0] - depth_truth) / depth_truth
    median = float(np.median(relative[correct])) if correct.any() else math.nan
    p90 = float(np.percentile(relative[correct], 90)) if correct.any() else math.nan
    share = wrong.sum() / max(judged.sum(), 1)
    depths = points[valid, 0]
    features_b = counts.get('last_frame.features_b', '?')
    # The row search detects in the left image only and searches the right one's rows.
    searched = 'left features, searched along the right rows' if str(features_b) == '0' else \
        f'/ {features_b} features'
    print(f'matcher: {len(columns)} pairs from {counts.get("last_frame.features_a", "?")} '
          f'{searched} (ratio test dropped '
          f'{counts.get("last_frame.rejected_ratio", "?")}, cross-check '
          f'{counts.get("last_frame.rejected_cross_check", "?")}, refinement '
          f'{_refine_drops(counts)}), '
          f'{counts.get("last_frame.milliseconds", "?")} ms in the node', flush=True)
    print(f'triangulation: {valid.sum()} valid points of {len(points)}, depth '
          f'{np.min(depths):.2f}-{np.max(depths):.2f} m; image-to-points latency '
          f'{1e3 * np.median(latencies):.1f} ms (median of {len(latencies)} frames)', flush=True)
    print(f'ground truth: {judged.sum()} valid points with reliable ground truth; '
          f'{correct.sum()} correct (disparity within {_CORRECT_PX:g} px), {wrong.sum()} wrong '
          f'({share:.1%}); median |disparity error| '
          f'{np.median(np.abs(error_px[correct])):.3f} px', flush=True)
    print(f'depth of correct matches vs ground truth: median relative error {median:.3%}, '
          f'90th percentile {p90:.3%}', flush=True)
    if correct.sum() < _MIN_CORRECT:
        failures.append(f'only {correct.sum()} correct matches (expected >= {_MIN_CORRECT})')
    if not median < _MAX_MEDIAN_RELATIVE:
        failures.append(f'median relative depth error {median:.3%} >= '
                        f'{_MAX_MEDIAN_RELATIVE:.0%}')
    if not share < _MAX_WRONG_SHARE:
        failures.append(f'{share:.1%} wrong matches (expected < {_MAX_WRONG_SHARE:.0%})')
    _plot(output / PLOT_NAME, pair, uv_left, points, valid, correct, wrong, depth_truth)
    print(f'demo --real: wrote {output / PLOT_NAME}, {parameters} and the node logs in '
          f'{output}', flush=True)
    elapsed = time.monotonic() - start
    if failures:
        print(f'summary: FAILED {len(failures)} check(s) in {elapsed:.1f} s: {failures[0]}')
        return 1
    print(f'summary: PASSED in {elapsed:.1f} s: {correct.sum()} correct matches, median '
          f'depth error {median:.2%}, {share:.1%} wrong matches left after validation')
    return 0


def _refine_drops(counts):
    total = 0
    for key in ('refine_border', 'refine_search_edge', 'low_correlation'):
        try:
            total += int(counts.get(f'last_frame.rejected_{key}', 0))
        except ValueError:
            pass
    return total


def _plot(path, pair, uv_left, points, valid, correct, wrong, depth_truth):
    """Left image with features coloured by depth; estimated vs ground-truth depth."""
    from matplotlib.figure import Figure

    figure = Figure(figsize=(14, 5.5), layout='constrained')
    image_axes, depth_axes = figure.subplots(1, 2, width_ratios=(1.6, 1))
    image_axes.imshow(pair.left)
    shown = valid
    scatter = image_axes.scatter(uv_left[shown, 0], uv_left[shown, 1], c=points[shown, 0],
                                 s=10, cmap='turbo', edgecolors='none')
    image_axes.scatter(uv_left[wrong, 0], uv_left[wrong, 1], s=40, facecolors='none',
                       edgecolors='white', linewidths=1.2,
                       label='wrong match (disparity off by > 1 px)')
    figure.colorbar(scatter, ax=image_axes, label='depth from the node [m]', shrink=0.85)
    image_axes.set_title(f'Left image: {shown.sum()} triangulated features, coloured by depth')
    image_axes.legend(loc='lower left', fontsize='small')
    image_axes.set_axis_off()
    low, high = np.nanmin(depth_truth[valid]), np.nanmax(depth_truth[valid])
    depth_axes.plot([low, high], [low, high], color='black', linewidth=0.8, label='equal')
    depth_axes.scatter(depth_truth[correct], points[correct, 0], s=6, c='tab:blue',
                       label=f'correct ({correct.sum()})')
    depth_axes.scatter(depth_truth[wrong], points[wrong, 0], s=14, c='tab:red', marker='x',
                       label=f'wrong ({wrong.sum()})')
    depth_axes.set_xlabel('ground-truth depth [m] (Middlebury disparity)')
    depth_axes.set_ylabel('depth from the node [m]')
    depth_axes.set_title('Estimated vs ground-truth depth')
    depth_axes.grid(True, alpha=0.3)
    depth_axes.legend(loc='upper left', fontsize='small')
    figure.savefig(path, dpi=100)
