# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
#
# rosdoc2 (docs.ros.org): the Sphinx project in doc/, nothing generated from the
# code (its pages are written in doc/; the parameter tables come from the
# nodes' declarations through doc/_ext/parameter_tables.py).
type: 'rosdoc2 config'
version: 1

---

settings:
  generate_package_index: true
  always_run_doxygen: false
  enable_breathe: false
  enable_exhale: false
  always_run_sphinx_apidoc: false
  python_source: 'stereo_normal_ros'

builders:
  - sphinx: {
      name: 'stereo_normal_ros',
      sphinx_sourcedir: 'doc',
      output_dir: ''
  }
