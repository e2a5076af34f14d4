#!/usr/bin/env bash
# Does the paper's trim make students drop what their teacher holds? Session 22's students held their object on
# the last step in 0.3-1.1% of episodes, the torus student in 1% where its teacher held in 100%; the stored
# trajectories end at first success + 60 (about step 70 of 200), so a student never sees the rest of an episode.
#
# One teacher that holds (default: session 21's bowl teacher, held 32 of 32 on the CPU), one object, the full task
# (configs/demo_lease.yaml: T = 200, the goal 0.3 m up) on the CPU: fresh poses, an S-Encoder, then per trim a
# rollout of the same poses, a small student trained with the same seed on it and its eval (success and held).
#
#   bash tools/trim_hold_probe.sh [TEACHERS [OBJECT [WORK [TRIMS]]]]
#   bash tools/trim_hold_probe.sh .devdata/teachers21 bowl_000 /tmp/trim_probe "60 200"
#
# The last lines are one row per trim; docs/results/logs/trim_hold_probe_cpu.log is such a run. Each stage resumes
# where its output is complete, so a rerun after a stop goes on.
set -euo pipefail
TEACHERS=${1:-.devdata/teachers21}
OBJECT=${2:-bowl_000}
WORK=${3:-/tmp/trim_probe}
TRIMS=${4:-"60 200"}
LIB64=${LIB64:-.devdata/slim/lib64}
PY=${PY:-.venv/bin/python}
UGT=${UGT:-.venv/bin/ugt}
STEPS=${STEPS:-600}
BATCH=${BATCH:-128}
SEED=${SEED:-0}

[ -f "$TEACHERS/$OBJECT/config.json" ] || { echo "trim_hold_probe: no teacher $TEACHERS/$OBJECT (config.json); pass a teachers folder holding $OBJECT" >&2; exit 2; }
[ -f "$LIB64/library.json" ] || { echo "trim_hold_probe: no library at $LIB64; run tools/device_prep.sh (it builds .devdata/slim/lib64) or set LIB64" >&2; exit 2; }
mkdir -p "$WORK"

# A copy of the library without its poses: more poses for the one object than the smoke set's 4 + 4.
if [ ! -f "$WORK/lib/library.json" ]; then
  rm -rf "$WORK/lib.part" && cp -r "$LIB64" "$WORK/lib.part"
  rm -f "$WORK/lib.part/poses.json" "$WORK"/lib.part/objects/*/poses.npy
  mv "$WORK/lib.part" "$WORK/lib"
fi

base=(poses.train=16 poses.rollout=64 poses.eval=32 poses.worlds=112 poses.device=cpu
      encoder.iterations=300 encoder.batch_size=32 encoder.checkpoint_every=100 encoder.device=cpu
      rollout.trajectories_per_object=64 rollout.worlds=64 rollout.device=cpu
      student.blocks=2 student.d_model=128 student.heads=4 student.ffn=512 "student.head_dims=[256, 256]"
      student.batch_size=$BATCH student.steps=$STEPS student.checkpoint_every=500 student.compile=false
      student.device=cpu student.seed=$SEED
      eval.episodes_per_object=32 eval.worlds=32 eval.device=cpu eval.diversity_trajectories=2)
# EXTRA: more preset keys, e.g. EXTRA="env.scene.multiccd=false" to evaluate in the scene a multiccd-off teacher trained in
read -r -a extra <<< "${EXTRA:-}"
base+=("${extra[@]}")

$PY tools/preset_set.py configs/demo_lease.yaml "${base[@]}" --out "$WORK/base.yaml" > /dev/null
echo "== poses ($OBJECT: 16 train, 64 rollout, 32 eval)"
$UGT poses --library "$WORK/lib" --preset "$WORK/base.yaml" --objects "$OBJECT"
echo "== S-Encoder"
[ -f "$WORK/encoder_s/checkpoint.pt" ] && [ -f "$WORK/encoder_s/train.json" ] || \
  $UGT encoder train --kind s --library "$WORK/lib" --out "$WORK/encoder_s" --preset "$WORK/base.yaml" --device cpu

# each student and eval folder is named by trim, seed and (where not the default 600) steps
tag="_s$SEED"; [ "$STEPS" = 600 ] || tag="${tag}_n$STEPS"
rows=()
for trim in $TRIMS; do
  $PY tools/preset_set.py "$WORK/base.yaml" rollout.trim_after_success="$trim" --out "$WORK/trim$trim.yaml" > /dev/null
  echo "== trim_after_success $trim: rollout"
  $UGT rollout --library "$WORK/lib" --teachers "$TEACHERS" --store "$WORK/store$trim" --preset "$WORK/trim$trim.yaml" \
    --objects "$OBJECT" --device cpu || true  # fewer than 64 kept is reported, not fatal: the student trains on what is there
  $UGT trajectories info "$WORK/store$trim"
  echo "== trim_after_success $trim: student ($STEPS steps of batch $BATCH, seed $SEED)"
  [ -f "$WORK/student${trim}$tag/train.json" ] || \
    $UGT distill --store "$WORK/store$trim" --library "$WORK/lib" --s-encoder "$WORK/encoder_s" --out "$WORK/student${trim}$tag" \
      --preset "$WORK/trim$trim.yaml" --no-progress
  echo "== trim_after_success $trim: eval"
  $UGT eval --library "$WORK/lib" --policy "student:$WORK/student${trim}$tag" --out "$WORK/eval${trim}$tag" --preset "$WORK/trim$trim.yaml" \
    --objects "$OBJECT" --splits train --no-progress
  rows+=("$($PY - "$WORK/eval${trim}$tag/eval.json" "$WORK/store$trim" "$trim" <<'EOF'
import json, sys
from pathlib import Path
e = json.loads(Path(sys.argv[1]).read_text())
m = json.loads((Path(sys.argv[2]) / "manifest.json").read_text())
s = e["splits"]["train"]
print(f"trim_after_success {sys.argv[3]:>4}: {s['episodes']} eval episodes, success {s['success']:.3f}, "
      f"held at the end {s['held']:.3f}; student trained on {m['trajectories']} trajectories, {m['steps']} steps")
EOF
)")
done
echo "== result ($OBJECT, teacher $TEACHERS/$OBJECT)"
printf '%s\n' "${rows[@]}"
