#!/usr/bin/env bash
# The main job on the embedded default: set up (tools/setup.sh), then `ugt pipeline --preset smoke` on the
# default object library: hand, library, poses, teachers, rollout, S-Encoder, student, evaluation, then the
# vision branch (vision rollout, V-Encoder, vision student, its evaluation). Outputs go
# to runs/smoke (re-running resumes); it ends by printing where the report is. Extra args go to the pipeline
# (e.g. --preset demo on a GPU machine).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bash "$root/tools/setup.sh"
cd "$root"
exec "${UGT_VENV:-$root/.venv}/bin/ugt" pipeline --preset smoke --out "${UGT_RUN_DIR:-$root/runs/smoke}" "$@"
