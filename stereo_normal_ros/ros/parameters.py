# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""What the package's nodes share about their parameters: descriptors and reading them."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, ParameterUninitializedException
from rclpy.parameter import Parameter

__all__ = ['coerced', 'declare_parameters', 'descriptor', 'parameter_value',
           'parameter_values']

_ARRAY_TYPES = (Parameter.Type.BYTE_ARRAY, Parameter.Type.BOOL_ARRAY,
                Parameter.Type.INTEGER_ARRAY, Parameter.Type.DOUBLE_ARRAY,
                Parameter.Type.STRING_ARRAY)


def descriptor(description, *, read_only=False, floating=None, integer=None):
    """Return a ParameterDescriptor with a description and an optional range."""
    return ParameterDescriptor(
        description=description, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=floating[0], to_value=floating[1])]
        if floating else [],
        integer_range=[IntegerRange(from_value=integer[0], to_value=integer[1], step=1)]
        if integer else [])


def parameter_value(node, name):
    """Return a declared parameter's value, None when it is not set."""
    try:
        parameter = node.get_parameter(name)
    except ParameterUninitializedException:
        return None
    return None if parameter.type_ == Parameter.Type.NOT_SET else parameter.value


def parameter_values(node, names, changes=()):
    """Return ``{name: value}`` of ``names``, with the Parameters ``changes`` applied."""
    values = {name: parameter_value(node, name) for name in names}
    for parameter in changes:
        values[parameter.name] = parameter.value
    return values


def type_text(parameter_type):
    """Return how a parameter type reads in an error line ('a number', 'a string', ...)."""
    return {Parameter.Type.DOUBLE: 'a number', Parameter.Type.INTEGER: 'an integer',
            Parameter.Type.BOOL: 'true or false', Parameter.Type.STRING: 'a string',
            Parameter.Type.DOUBLE_ARRAY: 'a list of numbers',
            Parameter.Type.INTEGER_ARRAY: 'a list of integers',
            Parameter.Type.STRING_ARRAY: 'a list of strings',
            Parameter.Type.BOOL_ARRAY: 'a list of true/false',
            Parameter.Type.NOT_SET: 'not set'}.get(parameter_type, str(parameter_type))


def coerced(parameter, declared):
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


def declare_parameters(node, items):
    """
    Declare ``(name, (default or type, descriptor))`` items on ``node``, in order.

    Values from a params file or the command line are coerced as
    :func:`coerced` does; any other type mistake is one ValueError naming the
    parameter, what it must be and what it got (the nodes' ``main`` prints
    it as one line).
    """
    overrides = getattr(node, '_parameter_overrides', {})
    for name, (default, text) in items:
        declared = default if isinstance(default, Parameter.Type) else \
            Parameter.Type.from_parameter_value(default)
        if name in overrides:
            overrides[name] = coerced(overrides[name], declared)
        try:
            node.declare_parameter(name, default, text)
        except InvalidParameterTypeException:
            given = overrides.get(name)
            raise ValueError(
                f'parameter {name} must be {type_text(declared)}, got '
                f'{given.value!r} ({type_text(given.type_)})') from None
