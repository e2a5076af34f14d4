#!/usr/bin/env bash
# The main job on the embedded default: set up (tools/setup.sh), convert the Shadow Hand, build the default
# object library and summarise it. Outputs go to runs/default (re-running resumes). Extra args go to `build`.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bash "$root/tools/setup.sh"
ugt="${UGT_VENV:-$root/.venv}/bin/ugt"
out=${UGT_RUN_DIR:-$root/runs/default}
"$ugt" assets hand --out "$out/hand"
"$ugt" assets build --preset default --out "$out/library" "$@"
"$ugt" assets info "$out/library"
echo "done: hand in $out/hand, object library in $out/library"
