#!/usr/bin/env bash
# SPDX-FileCopyrightText: 2026 stereo_normal_ros contributors
# SPDX-License-Identifier: Apache-2.0
#
# Set up .venv if needed, then run the package's main job: the node demo on
# the default config (synthetic rover scene over localhost DDS). Extra
# arguments go to the command (e.g. --frames 20 --output /some/dir).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
cd "${repo_root}"
exec "${PY}" -m stereo_normal_ros demo "$@"
