#!/usr/bin/env bash
# Teachers brought home from a lease (teacher_<id>.tar files, tools/pack_actors.py, or their unpacked folders),
# split into carry folders for the next lease: .devteach/c0, c1, ... each under what one device call carries
# beside the tracked tree (56 MiB; a call carries 64 MiB in all), git-ignored.
#
#   bash tools/stage_teachers.sh .devdata/teachers26      # a folder of teacher folders (config.json, done.json, model)
#
# Then, back to back on the warm machine (it goes back after 30 s idle), one call per part:
#   run("mkdir -p /tmp/teachers_in && cp .devteach/cK/*.tar /tmp/teachers_in/", carry=[".devteach/cK"])
# and the lease's pipeline line with TEACHERS_FROM=/tmp/teachers_in (tools/device_session.sh).
set -euo pipefail
src=${1:?usage: bash tools/stage_teachers.sh DIR (a folder of teacher folders, each with done.json)}
[ -d "$src" ] || { echo "stage_teachers: $src is not a folder" >&2; exit 2; }
src=$(cd "$src" && pwd)
cd "$(dirname "$0")/.."
out=${DEVTEACH:-.devteach}  # tests put it elsewhere; the default is git-ignored here
[ "$out" != .devteach ] || { mkdir -p .git/info && { grep -qx "/.devteach/" .git/info/exclude 2>/dev/null || echo "/.devteach/" >> .git/info/exclude; }; }
tmp=$(mktemp -d)
n=0
for d in "$src"/*/; do
  oid=$(basename "$d")
  [ -f "$d/done.json" ] || { echo "stage_teachers: $d has no done.json (unfinished): skipped" >&2; continue; }
  ck=$(ls "$d" | grep -E '^model_[0-9]+[.]pt$' | sort -t_ -k2 -n | tail -1 || true)
  [ -n "$ck" ] || { echo "stage_teachers: $d has no model_*.pt: skipped" >&2; continue; }
  tar -cf "$tmp/teacher_$oid.tar" -C "$src" "$oid/config.json" "$oid/done.json" "$oid/$ck"
  n=$((n + 1))
done
[ "$n" -gt 0 ] || { echo "stage_teachers: no finished teacher in $src" >&2; rm -rf "$tmp"; exit 2; }
rm -rf "$out" && mkdir -p "$out"
part=0 used=0 limit=$(( ${PART_KIB:-57344} * 1024 ))  # 56 MiB a part
for t in $(ls -S "$tmp"/teacher_*.tar); do
  size=$(stat -c %s "$t")
  if [ "$used" -gt 0 ] && [ $((used + size)) -gt "$limit" ]; then part=$((part + 1)); used=0; fi
  mkdir -p "$out/c$part" && mv "$t" "$out/c$part/" && used=$((used + size))
done
rm -rf "$tmp"
echo "stage_teachers: $n teachers in $((part + 1)) part(s): $(for c in "$out"/c*; do printf '%s %s (%s)  ' "$c" "$(ls "$c" | wc -l)" "$(du -sh "$c" | cut -f1)"; done)"
