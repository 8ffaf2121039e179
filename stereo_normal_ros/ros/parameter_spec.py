# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Each node parameter described once: name, type, default, range, description.

Pure Python (no rclpy). The nodes declare their parameters from these specs
(:func:`stereo_normal_ros.ros.parameters.declare_specs`), the config
builders check ranges with :func:`check_ranges`, and the documentation's
tables come from :func:`rst_table`. A per-camera parameter has the
placeholder ``{camera}`` in its name and description
(``cameras.{camera}.position``); :meth:`ParameterSpec.for_camera` fills it in.
"""

from dataclasses import dataclass, replace
import math
import numbers
from typing import Any, Iterable, Mapping

__all__ = ['CAMERA', 'KINDS', 'ParameterSpec', 'check_ranges', 'expand', 'rst_table']

#: The placeholder of per-camera parameters.
CAMERA = '{camera}'

#: The parameter types a spec may have (rclpy's, in lower case).
KINDS = ('bool', 'integer', 'double', 'string', 'double_array', 'integer_array',
         'string_array', 'bool_array')

_ELEMENT = {'bool': bool, 'integer': int, 'double': float, 'string': str}


@dataclass(frozen=True)
class ParameterSpec:
    """
    One node parameter.

    Attributes
    ----------
    name : str
        Parameter name; ``{camera}`` for a per-camera parameter.
    kind : str
        One of :data:`KINDS`.
    default : object
        The default value; None: no default, the parameter must be given.
    description : str
        What it means (``{camera}`` where it names the camera).
    low, high : float or int, optional
        Inclusive range of an 'integer' or 'double' parameter.
    read_only : bool
        True: fixed at start-up.

    """

    name: str
    kind: str
    default: Any
    description: str
    low: float | int | None = None
    high: float | int | None = None
    read_only: bool = False

    def __post_init__(self) -> None:
        """Check that kind, default and range agree."""
        if self.kind not in KINDS:
            raise ValueError(f'{self.name}: kind must be one of {", ".join(KINDS)}, '
                             f'got {self.kind!r}')
        if (self.low is None) != (self.high is None):
            raise ValueError(f'{self.name}: give both ends of the range or neither')
        if self.low is not None and self.kind not in ('integer', 'double'):
            raise ValueError(f'{self.name}: only integer and double parameters have a range')
        if self.default is not None:
            element = _ELEMENT[self.kind.replace('_array', '')]
            values = self.default if self.kind.endswith('_array') else [self.default]
            if self.kind.endswith('_array') and not isinstance(self.default, (list, tuple)):
                raise ValueError(f'{self.name}: the default of a {self.kind} must be a list')
            if not all(type(v) is element for v in values):
                raise ValueError(f'{self.name}: the default {self.default!r} is no {self.kind}')
            if self.low is not None and not self.low <= self.default <= self.high:
                raise ValueError(f'{self.name}: the default {self.default!r} is outside '
                                 f'[{self.low}, {self.high}]')

    @property
    def per_camera(self) -> bool:
        """Whether the name has the ``{camera}`` placeholder."""
        return CAMERA in self.name

    def for_camera(self, camera: str) -> 'ParameterSpec':
        """Return the spec of camera ``camera`` (the placeholder filled in)."""
        return replace(self, name=self.name.replace(CAMERA, camera),
                       description=self.description.replace(CAMERA, camera))

    def range_text(self) -> str:
        """Return the range as ``[low, high]``, '' without one."""
        if self.low is None:
            return ''
        if self.kind == 'integer':
            return f'[{self.low}, {self.high}]'
        return f'[{self.low:.7g}, {self.high:.7g}]'


def expand(specs: Iterable[ParameterSpec], camera_names: Iterable[str]) -> list[ParameterSpec]:
    """
    Return the specs with every per-camera one repeated for each camera.

    The parameters of the whole node first, in order, then each camera's
    (camera by camera): the order the nodes declare them in.
    """
    specs = list(specs)
    result = [spec for spec in specs if not spec.per_camera]
    for camera in camera_names:
        result.extend(spec.for_camera(camera) for spec in specs if spec.per_camera)
    return result


def check_ranges(specs: Iterable[ParameterSpec], values: Mapping[str, Any]) -> None:
    """
    Check every ranged parameter of ``values`` against its spec.

    Parameters missing from ``values`` (or None) are not checked.

    Raises
    ------
    ValueError
        Naming the parameter, the range and the value.

    """
    for spec in specs:
        if spec.low is None or values.get(spec.name) is None:
            continue
        value = values[spec.name]
        if spec.kind == 'integer':
            good = isinstance(value, numbers.Integral) and not isinstance(value, bool) and \
                spec.low <= value <= spec.high  # type: ignore[operator]  # no ABC operators
            what = 'an integer'
        else:
            good = isinstance(value, numbers.Real) and not isinstance(value, bool) and \
                math.isfinite(value) and spec.low <= value <= spec.high  # type: ignore[operator]
            what = 'a number'
        if not good:
            raise ValueError(f'{spec.name} must be {what} in {spec.range_text()}, '
                             f'got {value!r}')


def _literal(value: object) -> str:
    """Return a value as it is written in a parameter file."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_literal(v) for v in value) + ']'
    return str(value)


def _cell(text: str) -> str:
    """Return ``text`` for a list-table cell, reStructuredText's markup characters escaped."""
    for character in ('\\', '*', '|', '`', '_', '<'):
        text = text.replace(character, '\\' + character)
    return text.replace('\n', ' ')


def rst_table(specs: Iterable[ParameterSpec]) -> str:
    """
    Return a reStructuredText list-table of the parameters.

    Columns: name, type, default (``(required)`` when none), range,
    read-only, description.
    """
    lines = ['.. list-table::', '   :header-rows: 1', '',
             '   * - Name', '     - Type', '     - Default', '     - Range',
             '     - Read-only', '     - Description']
    for spec in specs:
        default = '(required)' if spec.default is None else f'``{_literal(spec.default)}``'
        cells = [f'``{spec.name}``', spec.kind, default, spec.range_text(),
                 'yes' if spec.read_only else 'no', _cell(spec.description)]
        lines.append(f'   * - {cells[0]}')
        lines.extend(f'     - {cell}'.rstrip() for cell in cells[1:])
    return '\n'.join(lines) + '\n'
