# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""The demo's plot: top (x-y) and side (x-z) views, truth vs what the node triangulated."""

import pathlib
from typing import TYPE_CHECKING, Union

import numpy as np

if TYPE_CHECKING:
    from stereo_normal_ros.tools.demo_session import DemoSession

__all__ = ['plot']


def plot(session: 'DemoSession', path: Union[str, pathlib.Path]) -> None:
    """Write the top (x-y) and side (x-z) views, truth vs triangulated, as a PNG."""
    from matplotlib.figure import Figure

    truths, results, wrongs = [], [], []
    for frame, r in zip(session.frames, session.results):
        good = r['valid_mask'] & ~frame.wrong_match
        truths.append(frame.points_base_m[good])
        results.append(r['points'][good])
        wrongs.append(r['points'][r['valid_mask'] & frame.wrong_match])
    truth = np.concatenate(truths) if truths else np.empty((0, 3))
    result = np.concatenate(results) if results else np.empty((0, 3))
    accepted_wrong = np.concatenate(wrongs) if wrongs else np.empty((0, 3))
    scene = session.scene
    centres = np.stack([camera.position_m for camera in scene.cameras])

    figure = Figure(figsize=(11, 8), layout='constrained')
    top, side = figure.subplots(2, 1, height_ratios=(2, 1))
    for axes, column, label in ((top, 1, 'y (left) [m]'), (side, 2, 'z (up) [m]')):
        axes.scatter(truth[:, 0], truth[:, column], s=1, c='black', alpha=0.6,
                     label='truth', rasterized=True)
        axes.scatter(result[:, 0], result[:, column], s=1, c='tab:blue', alpha=0.25,
                     label='triangulated by the node', rasterized=True)
        if accepted_wrong.size:
            axes.scatter(accepted_wrong[:, 0], accepted_wrong[:, column], s=8, c='tab:red',
                         marker='x', label='wrong matches the epipolar test cannot see')
        axes.scatter(centres[:, 0], centres[:, column], s=30, c='tab:green', marker='^',
                     label='cameras')
        axes.set_xlim(0.0, 18.0)
        axes.set_xlabel(f'x (forward) [m], {scene.base_frame}')
        axes.set_ylabel(label)
        axes.grid(True, alpha=0.3)
    top.set_ylim(-6.0, 6.0)
    top.set_title(f'Top view: {len(session.results)} frames, {len(truth)} valid correct '
                  'matches (0.3 px noise)')
    top.legend(loc='upper left', markerscale=4, fontsize='small')
    side.set_ylim(-0.5, 2.0)
    side.set_title('Side view (the error grows with the square of the range)')
    figure.savefig(path, dpi=100)
