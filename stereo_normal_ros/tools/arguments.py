# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""Argument types shared by the package's commands (argparse ``type=``)."""

import argparse
import math


def positive_int(text):
    """Return ``text`` as an int > 0, or raise ``argparse.ArgumentTypeError``."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text!r}')
    return value


def non_negative_float(text):
    """Return ``text`` as a finite float >= 0, or raise ``argparse.ArgumentTypeError``."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0.0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a number >= 0, got {text!r}')
    return value


def positive_float(text: str) -> float:
    """Return ``text`` as a finite float > 0, or raise ``argparse.ArgumentTypeError``."""
    try:
        value = float(text)
    except ValueError:
        value = 0.0
    if not value > 0.0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'must be a number > 0, got {text!r}')
    return value
