#!/usr/bin/env bash
# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
#
# Set up .venv if needed, then run the whole test suite. Extra arguments go
# to pytest (e.g. scripts/test.sh -k geometry).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "${repo_root}"
exec "${PY}" -m pytest "$@"
