# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""What the tests of the principal-point correction share: scales per model, the paper's rows."""

import numpy as np

#: Depth spread of the simulated marks per line model (plate: mm; digital: plane units).
SPREAD = {'plate': 800.0, 'digital': 1.0}
#: Size of a correction per line model (plate: mm, digital: px).
SIZE = {'plate': 0.05, 'digital': 2.0}


def rig_anchors(rig):
    """Return the anchors of a simulated rig's lines: its principal points (plate) or anchors."""
    return rig.principal_points if rig.model == 'plate' else rig.anchors


def paper_rows(rig, corrections):
    """Rows of DESIGN.md section 2, written out per camera (M, n, 3)."""
    obs = rig.observations
    x, y = obs[..., 0], obs[..., 1]
    alpha, beta = corrections[:, 0], corrections[:, 1]
    if rig.model == 'plate':
        x0, y0 = rig.principal_points[:, 0], rig.principal_points[:, 1]
        third = x0 * y - y0 * x + alpha * (y0 + y) - beta * (x0 + x)
    else:
        ax, ay = rig.anchors[:, 0], rig.anchors[:, 1]
        third = ax * (y - beta) - ay * (x - alpha)
    return np.stack([y - beta, x - alpha, third], axis=-1)
