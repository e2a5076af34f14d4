#!/usr/bin/env bash
# Set up .venv for ugt: the CPU torch build where there is no NVIDIA GPU, the CUDA build where there is one,
# then ugt itself (editable) with its test extras. Re-running is cheap: it skips when pyproject.toml is unchanged.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
py=${PYTHON:-python3}
venv=${UGT_VENV:-$root/.venv}
stamp="$venv/.ugt-setup-$(sha256sum pyproject.toml | cut -c1-16)"
if [ -f "$stamp" ]; then exit 0; fi

echo "[setup] creating $venv" >&2
"$py" -m venv "$venv"
pip="$venv/bin/python -m pip"
$pip install -q --upgrade pip 2>&1 | grep -v '^WARNING' || true
if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
  echo "[setup] NVIDIA GPU found: installing the CUDA build of torch" >&2
  $pip install -q "torch>=2.4" 2>&1 | grep -v '^WARNING' || true
else
  echo "[setup] no GPU: installing the CPU build of torch" >&2
  $pip install -q "torch==2.13.0" 2>&1 | grep -v '^WARNING' || true
fi
$pip install -q -e ".[dev]" 2>&1 | grep -v '^WARNING' || true
# A venv that had MuJoCo 3 (the mujoco distribution held the `mujoco` module) loses that module when pip upgrades
# it to MuJoCo 4, whose mujoco is a meta-package: uninstalling 3.x removes the files mujoco-core has just written.
if ! "$venv/bin/python" -c "import mujoco" >/dev/null 2>&1; then
  core=$(grep -o '"mujoco-core==[0-9.]*"' pyproject.toml | tr -d '"')
  echo "[setup] import mujoco fails after the upgrade: reinstalling $core" >&2
  $pip install -q --no-deps --force-reinstall "$core" 2>&1 | grep -v '^WARNING' || true
fi
"$venv/bin/python" -c "import torch, warp, newton, mujoco, mujoco_warp, ugt" || { echo "[setup] install failed: see the pip output above" >&2; exit 1; }
rm -f "$venv"/.ugt-setup-*
touch "$stamp"
echo "[setup] ready: $venv" >&2
