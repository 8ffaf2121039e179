# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Sphinx directive ``parameter-table``: a node's parameter table from its declarations.

``.. parameter-table:: triangulation`` (or ``matcher``) imports the node's
``PARAMETERS`` (the :class:`stereo_normal_ros.ros.parameter_spec.ParameterSpec`
tuple every declaration of the node is made from) and inserts the
reStructuredText list-table that
:func:`stereo_normal_ros.ros.parameter_spec.rst_table` writes for it, so the
page can never list other parameters than the node declares. Per-camera names
show ``<camera>`` where the declaration has ``{camera}``. The tables carry the
class ``parameter-table``.
"""

import importlib

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective

#: The directive's argument: the module whose PARAMETERS describe that node.
CONFIG_MODULES = {
    'triangulation': 'stereo_normal_ros.ros.triangulation_config',
    'matcher': 'stereo_normal_ros.ros.matcher_config',
}
TABLE_CLASS = 'parameter-table'


def table_source(which: str) -> tuple:
    """
    Return the rst table of a node's parameters and the files it came from.

    Parameters
    ----------
    which : str
        A key of :data:`CONFIG_MODULES`.

    Returns
    -------
    text : str
        The list-table, ``{camera}`` written as ``<camera>``.
    files : list of str
        The modules read (for Sphinx to rebuild the page when they change).

    Raises
    ------
    ValueError
        For an unknown node, or when the modules cannot be imported.

    """
    if which not in CONFIG_MODULES:
        raise ValueError(f'unknown node {which!r}; one of {", ".join(sorted(CONFIG_MODULES))}')
    try:
        spec = importlib.import_module('stereo_normal_ros.ros.parameter_spec')
        config = importlib.import_module(CONFIG_MODULES[which])
        specs = config.PARAMETERS
    except (ImportError, AttributeError) as exc:
        raise ValueError(f'cannot read the parameters of the {which} node: {exc}') from None
    text = spec.rst_table(specs).replace('{camera}', '<camera>')
    return text, [m.__file__ for m in (spec, config) if getattr(m, '__file__', None)]


class ParameterTable(SphinxDirective):
    """``.. parameter-table:: <node>``: the node's generated parameter table."""

    required_arguments = 1
    has_content = False

    def run(self) -> list:
        """Parse the generated table in place of the directive."""
        try:
            text, files = table_source(self.arguments[0])
        except ValueError as exc:
            raise self.error(str(exc)) from None
        for path in files:
            self.env.note_dependency(path)
        source = f'<parameter-table {self.arguments[0]}>'
        lines = StringList(text.splitlines(), source=source)
        holder = nodes.container()
        self.state.nested_parse(lines, self.content_offset, holder)
        tables = list(holder.findall(nodes.table))
        if not tables:
            raise self.error(f'rst_table gave no table for the {self.arguments[0]} node')
        for table in tables:
            table['classes'].append(TABLE_CLASS)
        return holder.children


def setup(app) -> dict:
    """Register the directive."""
    app.add_directive('parameter-table', ParameterTable)
    return {'version': '1', 'parallel_read_safe': True, 'parallel_write_safe': True}
