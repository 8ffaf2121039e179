# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
"""
Sphinx configuration of the package's documentation (``doc/``).

Builds with Sphinx alone (``sphinx-build -W -b html doc <output>``) and under
rosdoc2 (``rosdoc2.yaml`` at the package root), which reads this file. The
one local extension, ``_ext/parameter_tables.py``, writes the nodes' parameter
tables from their declarations; it imports the package from this checkout
when the package is not installed.
"""

import os
import pathlib
import sys
import xml.etree.ElementTree as ElementTree


def _doc_dir():
    """Return the directory of these sources (rosdoc2 runs this file from another)."""
    here = pathlib.Path(globals().get('__file__', 'conf.py')).resolve().parent
    for candidate in (here, pathlib.Path.cwd(), pathlib.Path.cwd() / 'doc'):
        if (candidate / '_ext' / 'parameter_tables.py').is_file():
            return candidate
    raise RuntimeError('cannot find doc/_ext/parameter_tables.py')


DOC_DIR = _doc_dir()
PACKAGE_ROOT = DOC_DIR.parent
sys.path.insert(0, str(DOC_DIR / '_ext'))
if (PACKAGE_ROOT / 'stereo_normal_ros' / '__init__.py').is_file():
    sys.path.insert(0, str(PACKAGE_ROOT))

_package = ElementTree.parse(os.fspath(PACKAGE_ROOT / 'package.xml')).getroot()

project = 'stereo_normal_ros'
author = 'stereo_normal_ros contributors'
copyright = '2026, stereo_normal_ros contributors'  # noqa: A001 - Sphinx's name
release = _package.findtext('version')
version = '.'.join(release.split('.')[:2])

extensions = ['parameter_tables', 'sphinx.ext.mathjax']
master_doc = 'index'
exclude_patterns = ['_build']
templates_path = []
nitpicky = True
html_theme = 'alabaster'
html_title = f'{project} {release}'
html_show_sourcelink = False

# Read by rosdoc2 only: no markdown parser is needed, no API pages (autodoc
# of the whole package would import numba and compile nothing useful).
rosdoc2_settings = {
    'support_markdown': False,
    'enable_autodoc': False,
}
