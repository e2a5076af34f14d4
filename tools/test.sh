#!/usr/bin/env bash
# Set up (tools/setup.sh) and run the test suite on the CPU. Extra arguments go to pytest.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
bash "$root/tools/setup.sh"
cd "$root"
exec "${UGT_VENV:-$root/.venv}/bin/python" -m pytest "$@"
