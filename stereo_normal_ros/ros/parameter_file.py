# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
What a node gets from a ROS 2 parameter file, read without ROS.

rcl applies every section of a ``--params-file`` whose key matches the
node: the ``/**`` wildcard section to every node, then the node's own
(``<name>`` or ``/<name>``) over it. The
shipped ``config/stereo_normal.yaml`` gives the rig once, under ``/**``,
and each node's own keys under its name; :func:`node_parameters` merges
them the same way for the tools and tests that read the file.
"""

import pathlib

import yaml

__all__ = ['WILDCARD', 'flat_parameters', 'load_node_parameters', 'node_parameters']

#: The section rcl applies to every node.
WILDCARD = '/**'


def _merged(base: dict, update: dict) -> dict:
    """Return ``base`` with ``update`` over it, nested mappings merged key by key."""
    result = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(result.get(key), dict):
            result[key] = _merged(result[key], value)
        else:
            result[key] = value
    return result


def node_parameters(document: object, node_name: str, *, source: str = 'the file') -> dict:
    """
    Return the ``ros__parameters`` a node called ``node_name`` gets from a parameter file.

    Parameters
    ----------
    document : object
        The parsed YAML document.
    node_name : str
        The node's name (without namespace).
    source : str
        What to call the file in an error.

    Returns
    -------
    dict
        The parameters, nested as in the file: the ``/**`` section's with the
        node's own section over them.

    Raises
    ------
    ValueError
        If no section applies to the node.

    """
    parameters: dict
    found, parameters = False, {}
    document = document if isinstance(document, dict) else {}
    # rclpy takes the wildcard's first, then the node's own over them.
    for key in (WILDCARD, node_name, '/' + node_name):
        section = document.get(key)
        if isinstance(section, dict) and isinstance(section.get('ros__parameters'), dict):
            found = True
            parameters = _merged(parameters, section['ros__parameters'])
    if not found:
        raise ValueError(f'{source} has no "{node_name}: ros__parameters:" section')
    return parameters


def load_node_parameters(path: str | pathlib.Path, node_name: str) -> dict:
    """
    Read the parameters a node called ``node_name`` gets from the parameter file ``path``.

    Raises
    ------
    OSError
        If the file cannot be read.
    ValueError
        If it is not YAML or holds no parameters for the node.

    """
    text = pathlib.Path(path).read_text(encoding='utf-8')
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'{path} is not valid YAML: {exc}') from None
    return node_parameters(document, node_name, source=str(path))


def flat_parameters(parameters: dict, prefix: str = '') -> dict:
    """Return nested parameters as ``{dotted.name: value}`` (how the node declares them)."""
    flat = {}
    for key, value in parameters.items():
        if isinstance(value, dict):
            flat.update(flat_parameters(value, f'{prefix}{key}.'))
        else:
            flat[prefix + key] = value
    return flat
