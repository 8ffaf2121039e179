# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What the package's nodes share about their parameters: declaring and reading them.

The parameters are declared from their specs
(:class:`stereo_normal_ros.ros.parameter_spec.ParameterSpec`), one
``ParameterDescriptor`` each.
"""

from typing import Any, Iterable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from stereo_normal_ros.ros.parameter_spec import ParameterSpec

__all__ = ['PARAMETER_TYPES', 'coerced', 'declare_specs', 'descriptor', 'parameter_value',
           'parameter_values']

#: The rclpy parameter type of each spec kind.
PARAMETER_TYPES = {
    'bool': Parameter.Type.BOOL, 'integer': Parameter.Type.INTEGER,
    'double': Parameter.Type.DOUBLE, 'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY, 'integer_array': Parameter.Type.INTEGER_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY, 'bool_array': Parameter.Type.BOOL_ARRAY}

_ARRAY_TYPES = (Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY,
                Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY,
                Parameter.Type.STRING_ARRAY)


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """Return the ParameterDescriptor of ``spec``: description, read-only flag, range."""
    ranged = spec.low is not None
    return ParameterDescriptor(
        description=spec.description, read_only=spec.read_only,
        # ranged: low and high are both set (ParameterSpec checks it)
        floating_point_range=[FloatingPointRange(
            from_value=float(spec.low), to_value=float(spec.high))]  # type: ignore[arg-type]
        if ranged and spec.kind == 'double' else [],
        integer_range=[IntegerRange(
            from_value=int(spec.low), to_value=int(spec.high), step=1)]  # type: ignore[arg-type]
        if ranged and spec.kind == 'integer' else [])


def parameter_value(node: Node, name: str) -> Any:
    """Return a declared parameter's value, None when it is not set."""
    try:
        parameter = node.get_parameter(name)
    except ParameterUninitializedException:
        return None
    return None if parameter.type_ == Parameter.Type.NOT_SET else parameter.value


def parameter_values(node: Node, names: Iterable[str],
                     changes: Iterable[Parameter] = ()) -> dict:
    """Return ``{name: value}`` of ``names``, with the Parameters ``changes`` applied."""
    values = {name: parameter_value(node, name) for name in names}
    for parameter in changes:
        values[parameter.name] = parameter.value
    return values


def type_text(parameter_type: Parameter.Type) -> str:
    """Return how a parameter type reads in an error line ('a number', 'a string', ...)."""
    return {Parameter.Type.DOUBLE: 'a number', Parameter.Type.INTEGER: 'an integer',
            Parameter.Type.BOOL: 'true or false', Parameter.Type.STRING: 'a string',
            Parameter.Type.DOUBLE_ARRAY: 'a list of numbers',
            Parameter.Type.INTEGER_ARRAY: 'a list of integers',
            Parameter.Type.STRING_ARRAY: 'a list of strings',
            Parameter.Type.BOOL_ARRAY: 'a list of true/false',
            Parameter.Type.NOT_SET: 'not set'}.get(parameter_type, str(parameter_type))


def coerced(parameter: Parameter, declared: Parameter.Type) -> Parameter:
    """
    Return ``parameter`` as the declared type where that loses nothing, else as it is.

    An integer where a float is declared (``max_range_m: 100``, ``ros2 param
    set ... 100``), a list of integers for a list of floats, and an empty
    list for any list type (``[]`` has no element type to tell).
    """
    given = parameter.type_
    if given == declared:
        return parameter
    value = parameter.value
    if declared == Parameter.Type.DOUBLE and given == Parameter.Type.INTEGER:
        return Parameter(parameter.name, declared, float(value))
    if declared == Parameter.Type.DOUBLE_ARRAY and given == Parameter.Type.INTEGER_ARRAY:
        return Parameter(parameter.name, declared, [float(v) for v in value])
    if declared in _ARRAY_TYPES and given in _ARRAY_TYPES and len(value) == 0:
        return Parameter(parameter.name, declared, [])
    return parameter


def declare_specs(node: Node, specs: Sequence[ParameterSpec]) -> list[str]:
    """
    Declare the parameters of ``specs`` on ``node``, in order; return their names.

    The node-wide ones first; then, for every camera of ``camera_names``
    (declared by then), the per-camera ones. Values from a params file or
    the command line are coerced as :func:`coerced` does; any other type
    mistake is one ValueError naming the parameter, what it must be and
    what it got (the nodes' ``main`` prints it as one line).
    """
    names = []
    overrides = getattr(node, '_parameter_overrides', {})
    per_camera = [spec for spec in specs if spec.per_camera]
    queue = [spec for spec in specs if not spec.per_camera]
    while queue:
        spec = queue.pop(0)
        declared = PARAMETER_TYPES[spec.kind]
        name = spec.name
        if name in overrides:
            overrides[name] = coerced(overrides[name], declared)
        try:
            node.declare_parameter(name, declared if spec.default is None else spec.default,
                                   descriptor(spec))
        except InvalidParameterTypeException:
            given: Any = overrides.get(name)    # the Parameter that failed
            raise ValueError(
                f'parameter {name} must be {type_text(declared)}, got '
                f'{given.value!r} ({type_text(given.type_)})') from None
        names.append(name)
        if name == 'camera_names':
            for camera in parameter_value(node, 'camera_names') or ():
                queue.extend(spec.for_camera(camera) for spec in per_camera)
    return names
