# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Commands ``correct-principal-points`` and ``simulate-correction``.

The observation file format is :mod:`stereo_normal_ros.core.observations`.

Every user mistake raises ``ValueError`` naming the file and the problem;
the dispatcher (:mod:`stereo_normal_ros.tools.cli`) prints it as one ``error:`` line.
"""

import json
import math
import os
import sys
import textwrap

import numpy as np
from stereo_normal_ros.core.concurrency import MODELS
from stereo_normal_ros.core.correction import correct_principal_points
from stereo_normal_ros.core.correction_sim import simulate_rig, source_like_rig
from stereo_normal_ros.core.observations import (
    parse_observations, read_observations)
import yaml

_DEFAULT_ITERATIONS = 5
# Files from this size on print their reading progress (stderr).
_PROGRESS_BYTES = 8 * 1024 * 1024


def run_correction(observation_set, *, model=None, iterations=_DEFAULT_ITERATIONS):
    """
    Run the correction on a validated observation set.

    Parameters
    ----------
    observation_set : ObservationSet
        From :func:`read_observations` or :func:`parse_observations`.
    model : {'plate', 'digital'}, optional
        Overrides the file's model.
    iterations : int
        Maximum Gauss-Newton iterations.

    Returns
    -------
    tuple of (CorrectionResult, str)
        The result and the model used.

    Raises
    ------
    ValueError
        Naming the file: no model, digital cameras without anchor, or any
        problem the solver reports.

    """
    source = observation_set.source
    model = model or observation_set.model
    if model is None:
        raise ValueError(f'{source}: no model: put "model: plate" or "model: digital" in '
                         'the file or pass --model')
    anchors = None
    if model == 'digital':
        if observation_set.anchors is None:
            missing = ', '.join(observation_set.cameras_without_anchor)
            raise ValueError(f'{source}: the digital model needs an anchor for every '
                             f'camera; missing for {missing}')
        anchors = observation_set.anchors
    try:
        result = correct_principal_points(
            observation_set.observations, observation_set.principal_points,
            anchors=anchors, model=model, iterations=iterations,
            camera_names=observation_set.camera_names,
            references=observation_set.references, mark_ids=observation_set.mark_ids)
    except ValueError as exc:
        raise ValueError(f'{source}: {exc}') from None
    return result, model


def _gauge_note(model):
    layout = ('the principal points (fiducial crosses plus corrections)' if model == 'plate'
              else 'the camera anchors')
    return textwrap.fill(
        'Not determined by concurrency (the gauge, fixed to zero above): a common shift '
        'of all principal points in x and in y, and a common scaling of the layout of '
        f'{layout} about its centroid. The corrections are the minimum-norm solution '
        'orthogonal to these three directions; fix them by other means if needed (known '
        'reference coordinates absorb them, as in the verification below).', width=88)


def format_report(result, units=None, truth=None):
    """
    Return the printed report of a correction.

    Parameters
    ----------
    result : CorrectionResult
        From :func:`correct_principal_points`.
    units : str, optional
        Echoed in the header.
    truth : numpy.ndarray, shape (n, 2), optional
        True corrections' observable part, printed beside the recovered ones.

    Returns
    -------
    str

    """
    n = len(result.camera_names)
    lines = [f'Principal-point correction, {result.model} model: {n} cameras, '
             f'{len(result.mark_ids)} marks, {result.n_residuals} concurrency residuals'
             + (f' (units: {units})' if units else '')]
    if result.iterations == 0:
        lines.append('Solution: one-step linearised least squares (no Gauss-Newton '
                     'iterations)')
    else:
        state = 'converged' if result.converged else 'not converged'
        lines.append(f'Solution: one-step linearised least squares + {result.iterations} '
                     f'Gauss-Newton iteration(s), {state}')
    lines.append('')
    width = max(6, max(len(name) for name in result.camera_names))
    header = f'{"camera":<{width}}  {"alpha":>10}  {"beta":>10}'
    if truth is not None:
        header += f'  {"true alpha":>10}  {"true beta":>10}  {"error":>9}'
    header += '   principal point -> corrected'
    lines.append(header)
    for j, name in enumerate(result.camera_names):
        alpha, beta = result.corrections[j]
        row = f'{name:<{width}}  {alpha:+10.5f}  {beta:+10.5f}'
        if truth is not None:
            error = float(np.hypot(*(result.corrections[j] - truth[j])))
            row += f'  {truth[j, 0]:+10.5f}  {truth[j, 1]:+10.5f}  {error:9.2e}'
        (x0, y0), (x1, y1) = result.principal_points[j], result.corrected_principal_points[j]
        row += f'   ({x0:.4f}, {y0:.4f}) -> ({x1:.4f}, {y1:.4f})'
        lines.append(row)
    if truth is not None:
        lines.append('(true: the simulated corrections projected orthogonally to the gauge)')
    lines.append('')
    lines.append(_gauge_note(result.model))
    lines.append(f'Conditioning: rank {result.rank} of {2 * n - 3} observable ({2 * n} '
                 f'unknowns, 3 in the gauge), condition number {result.condition_number:.3g}')
    lines.append(f'  observable singular values {result.observable_singular_values[0]:.3g} '
                 f'.. {result.smallest_observable_singular_value:.3g}; along the gauge '
                 f'(noise floor) {result.gauge_singular_values[0]:.3g}')
    lines.append(f'Cost sum D^2: before {result.cost_before:.4g}, after {result.cost_after:.4g}')
    verification = result.verification
    if verification is not None:
        lines.append('')
        lines.append(f'Verification ({verification.mark_indices.size} reference marks: mean '
                     'of pairwise line intersections, similarity fit to the references):')
        lines.append(f'{"mark":>6}  {"dX before":>10}  {"dY before":>10}  {"dX after":>10}  '
                     f'{"dY after":>10}  near base line of')
        for row, index in enumerate(verification.mark_indices):
            before, after = verification.deviations_before[row], verification.deviations_after[row]
            pairs = ', '.join(f'{a}-{b}' for a, b in result.near_base_line_pairs[index])
            lines.append(f'{str(result.mark_ids[index]):>6}  {before[0]:+10.4f}  '
                         f'{before[1]:+10.4f}  {after[0]:+10.4f}  {after[1]:+10.4f}  '
                         f'{pairs or "-"}')
        ratio = verification.delta_r_before / max(verification.delta_r_after, 1e-300)
        lines.append(f'delta_r: before {verification.delta_r_before:.4g}, after '
                     f'{verification.delta_r_after:.4g} (all {verification.mark_indices.size} '
                     f'marks, {ratio:.3g}x smaller)')
        far = int(np.count_nonzero(~verification.near_base_line))
        if verification.delta_r_far_before is not None:
            lines.append(f'delta_r: before {verification.delta_r_far_before:.4g}, after '
                         f'{verification.delta_r_far_after:.4g} ({far} marks far from every '
                         'base line)')
        lines.append('(deviations and delta_r in the unit of the common plane frame)')
    return '\n'.join(lines)


def _check_iterations(value):
    if value < 0:
        raise ValueError(f'--iterations must be >= 0, got {value}')


def _progress_printer(path):
    """Return a progress callback printing every tenth of a long load to stderr, or None."""
    try:
        size = os.stat(path).st_size
    except OSError:
        return None         # read_observations says what is wrong
    if size < _PROGRESS_BYTES:
        return None
    printed = [0]

    def progress(fraction):
        tenth = int(fraction * 10)
        if tenth > printed[0]:
            printed[0] = tenth
            print(f'reading {path}: {10 * tenth} % of {size / 1e6:.0f} MB', file=sys.stderr,
                  flush=True)
    return progress


def _correct_command(args):
    _check_iterations(args.iterations)
    observation_set = read_observations(args.file, progress=_progress_printer(args.file))
    result, _ = run_correction(observation_set, model=args.model, iterations=args.iterations)
    if args.json:
        print(json.dumps(result.to_dict(units=observation_set.units), allow_nan=False))
    else:
        print(format_report(result, units=observation_set.units))
    return 0


def simulation_document(rig):
    """
    Return a simulated rig as an observation document (with a ``truth:`` block).

    Parameters
    ----------
    rig : SimulatedRig
        From :func:`simulate_rig` or :func:`source_like_rig`.

    Returns
    -------
    dict
        Ready for ``yaml.safe_dump``; plain Python numbers only.

    """
    cameras = {}
    for j, name in enumerate(rig.camera_names):
        entry = {'principal_point': rig.principal_points[j].tolist()}
        if rig.anchors is not None:
            entry['anchor'] = rig.anchors[j].tolist()
        cameras[name] = entry
    marks = []
    for m, mark_id in enumerate(rig.mark_ids):
        seen = {name: rig.observations[m, j].tolist()
                for j, name in enumerate(rig.camera_names)
                if np.all(np.isfinite(rig.observations[m, j]))}
        marks.append({'id': mark_id, 'reference': rig.references[m].tolist(),
                      'observations': seen})
    observable = rig.observable_truth()
    truth = {
        'corrections': {name: rig.true_corrections[j].tolist()
                        for j, name in enumerate(rig.camera_names)},
        'observable_corrections': {name: observable[j].tolist()
                                   for j, name in enumerate(rig.camera_names)},
        'noise': rig.noise,
        'camera_centres': rig.camera_centres.tolist(),
        'marks': rig.marks.tolist(),
    }
    return {'units': rig.units, 'model': rig.model, 'cameras': cameras, 'marks': marks,
            'truth': truth}


# Options a preset fixes, with their defaults otherwise.
_RIG_OPTIONS = {'cameras': 4, 'marks': 14, 'model': 'plate', 'depth_spread': 0.0}
PRESETS = ('source-like',)


def _simulated_rig(args):
    """Return the rig the options ask for and the header line that describes it."""
    if args.preset == 'source-like':
        given = [name for name in _RIG_OPTIONS if getattr(args, name) is not None]
        if given:
            options = ', '.join('--' + name.replace('_', '-') for name in given)
            raise ValueError(f'--preset source-like fixes the cameras, marks, model and '
                             f'depth spread; drop {options}')
        noise = {} if args.noise is None else {'noise': args.noise}
        rig = source_like_rig(seed=args.seed, **noise)
        return rig, (f'Simulated rig: source-like preset (plate model, 4 cameras at '
                     f'(+-300, +-300) mm, 14 crosses on a window, 9 far from every base '
                     f'line), noise {rig.noise:g}, seed {args.seed}')
    for name, default in _RIG_OPTIONS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
    if args.cameras < 3:
        raise ValueError(f'--cameras must be >= 3 for the correction, got {args.cameras}')
    if args.marks < 1:
        raise ValueError(f'--marks must be >= 1, got {args.marks}')
    if not (math.isfinite(args.depth_spread) and args.depth_spread >= 0):
        raise ValueError(f'--depth-spread must be a finite number >= 0, got '
                         f'{args.depth_spread}')
    rig = simulate_rig(args.cameras, args.marks, model=args.model, noise=args.noise,
                       depth_spread=args.depth_spread, seed=args.seed)
    return rig, (f'Simulated rig: {rig.model} model, {args.cameras} cameras, {args.marks} '
                 f'marks, noise {rig.noise:g}, depth spread {args.depth_spread:g}, seed '
                 f'{args.seed}')


def _simulate_command(args):
    _check_iterations(args.iterations)
    if args.noise is not None and not (math.isfinite(args.noise) and args.noise >= 0):
        raise ValueError(f'--noise must be a finite number >= 0, got {args.noise}')
    rig, header = _simulated_rig(args)
    document = simulation_document(rig)
    source = '<simulation>'
    if args.write:
        with open(args.write, 'w', encoding='utf-8') as stream:
            yaml.safe_dump(document, stream, sort_keys=False, default_flow_style=None)
        observation_set = read_observations(args.write)
        source = args.write
    else:
        observation_set = parse_observations(document, source=source)
    result, _ = run_correction(observation_set, iterations=args.iterations)
    truth = rig.observable_truth()
    if args.json:
        out = result.to_dict(units=rig.units)
        out['truth'] = {
            'corrections': document['truth']['corrections'],
            'observable_corrections': document['truth']['observable_corrections'],
            'noise': rig.noise}
        print(json.dumps(out, allow_nan=False))
        return 0
    print(header + (f'; written to {source}' if args.write else ''))
    print(format_report(result, units=rig.units, truth=truth))
    return 0


def register(subparsers):
    """
    Add ``correct-principal-points`` and ``simulate-correction`` to ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From ``ArgumentParser.add_subparsers``.

    """
    correct = subparsers.add_parser(
        'correct-principal-points',
        help='principal-point corrections of a rig of >= 3 cameras from marks',
        description="Find principal-point corrections that make every mark's lines "
                    'concurrent (Kozubsky & Ngo 1968, all camera triples, gauge fixed), '
                    'and verify them against reference coordinates if given.')
    correct.add_argument('file', metavar='FILE', help='YAML observation file')
    correct.add_argument('--model', choices=MODELS, help="overrides the file's model")
    correct.add_argument('--iterations', type=int, default=_DEFAULT_ITERATIONS,
                         metavar='K', help='maximum Gauss-Newton iterations after the '
                         f'one-step solution (default {_DEFAULT_ITERATIONS}; 0: the '
                         "source's one-step solution)")
    correct.add_argument('--json', action='store_true', help='print the result as JSON')
    correct.set_defaults(func=_correct_command)

    simulate = subparsers.add_parser(
        'simulate-correction',
        help='simulate a rig and run the principal-point correction on it',
        description='Generate a rig with known principal-point errors, optionally write '
                    'it as an observation file (truth in a separate truth: block), run '
                    "the correction and compare with the truth's observable part.")
    simulate.add_argument('--preset', choices=PRESETS,
                          help="a fixed rig instead of a random one: 'source-like', the "
                          "source's four-camera plate rig with 14 window crosses (2 um "
                          'noise unless --noise)')
    simulate.add_argument('--cameras', type=int, metavar='N',
                          help='number of cameras (default 4)')
    simulate.add_argument('--marks', type=int, metavar='M',
                          help='number of marks (default 14)')
    simulate.add_argument('--noise', type=float, default=None, metavar='S',
                          help='noise std of the offsets (default 0.001 mm plate, '
                          '0.05 px digital)')
    simulate.add_argument('--seed', type=int, default=0, metavar='K', help='random seed')
    simulate.add_argument('--model', choices=MODELS,
                          help='line model (default plate)')
    simulate.add_argument('--depth-spread', type=float, metavar='D',
                          help='marks spread below the plane by up to D plane units '
                          '(default 0: all in the plane)')
    simulate.add_argument('--iterations', type=int, default=_DEFAULT_ITERATIONS, metavar='K',
                          help=f'maximum Gauss-Newton iterations (default '
                          f'{_DEFAULT_ITERATIONS})')
    simulate.add_argument('--write', metavar='FILE',
                          help='also write the rig as an observation file')
    simulate.add_argument('--json', action='store_true', help='print the result as JSON')
    simulate.set_defaults(func=_simulate_command)


__all__ = ('format_report', 'register', 'run_correction', 'simulation_document')
