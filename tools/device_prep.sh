#!/usr/bin/env bash
# Everything a GPU lease carries, rebuilt at home on a fresh checkout (all of it git-ignored), before the
# first device call: a lease cannot wait for it (the machine goes back after 30 s idle).
#
#   bash tools/device_prep.sh          # after tools/setup.sh; ~30 minutes on 2 cores from nothing
#
# Each part is skipped where its output exists (delete it to rebuild); .devsrc is always re-archived, because
# it must be HEAD. What it makes, and what docs/gpu.md's plans carry:
#   .devwhl/c0..cN           the wheels the device lacks, in parts that fit beside the tracked tree in one call
#   .devsrc/ugt.tar          the project at HEAD (`git archive`, so uncommitted edits stay home), less docs/results
#   .devdata/libdefault.tgz  the default library (device_session unpacks it instead of building it there), with
#                            the demo_lease poses of the pipeline's 32 objects settled here (stamped)
#   .devdata/slim/lib64      the 64-object benchmark library with its smoke poses
#   .devdata/warpcache.tgz   sm_90 CUBINs of every Warp module the benchmark and the smoke pipeline load,
#                            rebuilt when .devdata/warpcache.stamp no longer matches the kernel sources
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || { echo "device_prep: no $PY; run bash tools/setup.sh first" >&2; exit 1; }
ugt() { "$PY" -m ugt.cli "$@"; }
mkdir -p .git/info .devdata
grep -qx "/.devdata/" .git/info/exclude 2>/dev/null || echo "/.devdata/" >> .git/info/exclude
part() { echo "[device_prep] $* ($(date +%T))"; }

# A call carries the tracked tree beside what it names, 64 MiB in all. stage.sh cuts 50 MB parts; with the
# tracked tree at 14.4 MiB (session 26, before its archived teacher curves were gzipped) a part no longer fit, so the
# bundle is cut again into parts of 64 MiB less the tracked tree and 1 MiB. The last, short part goes alone in
# its own call (it installs), and the session's first call carries no wheels.
tracked_bytes() { git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 | cut -f1; }  # what every call carries
part_mib_allowed() {  # 64 MiB less the tracked tree less 1 MiB
  echo $(( (64 * 1048576 - $(tracked_bytes)) / 1048576 - 1 ))
}
# The staged parts in order. part[0-9]*, not part*: .devwhl/part_mib is a sibling, and session 33's resplit moved it
# in as a seventh "part" (the bundle failed its checksum on the device in session 34)
wheel_parts() { ls .devwhl/c[0-9]*/part[0-9]* | sort -V; }
# .devwhl/wheels (stage.sh's download, pruned to our pins) -> .devwhl/c0..cN, each part with recv.sh and the
# manifest (parts, bundle checksum) that recv.sh reads
bundle_wheels() {
  local mib n sum i p
  mib=$(part_mib_allowed)
  rm -rf .devwhl/c[0-9]* .devwhl/bundle.tar .devwhl/part[0-9]*
  tar -C .devwhl -cf .devwhl/bundle.tar wheels
  sum=$(sha256sum .devwhl/bundle.tar | cut -d' ' -f1)
  (cd .devwhl && split -b "${mib}M" -d -a 1 bundle.tar part && rm bundle.tar)
  n=$(ls .devwhl/part[0-9]* | wc -l) i=0
  for p in $(ls .devwhl/part[0-9]* | sort -V); do
    mkdir -p ".devwhl/c$i" && mv "$p" ".devwhl/c$i/part$i" && cp ../shared/device/recv.sh ".devwhl/c$i/"
    printf '%s %s\n' "$n" "$sum" > ".devwhl/c$i/manifest"
    i=$((i + 1))
  done
  echo "$mib" > .devwhl/part_mib
  part "wheels cut into $n parts of $mib MiB (beside the tracked tree, under 64 MiB a call)"
}
# shared/device/wheels.txt pins Newton 1.8 / MuJoCo 3.17; pyproject has pinned Newton 1.9 / MuJoCo Warp 4.1 since
# session 37 (bench_env_alt, lease 37: 1,250,775 env-steps/s against 993,751). stage.sh is given our exact pins as
# well, and tools/device_wheels.py then removes each wheel pyproject pins at another version. Restaged when the
# pins change (.devwhl/pins.txt).
# mujoco-mjx at the pinned MuJoCo's version for bench_env's MJX peer (BENCH_MJX; JAX is the machine's own): not a
# dependency of ours, so pyproject does not pin it
pins=$("$PY" tools/device_wheels.py --specs)
pins="$pins mujoco-mjx==$(echo "$pins" | tr ' ' '\n' | sed -n 's/^mujoco-core==//p')"
if [ ! -f .devwhl/c0/recv.sh ] || [ ! -d .devwhl/wheels ] || [ "$(cat .devwhl/pins.txt 2>/dev/null)" != "$pins" ]; then
  part "staging the device wheels (pyproject's pins: $pins)"
  rm -rf .devwhl  # stage.sh adds to wheels already there: two versions of one package make pip refuse all
  # shellcheck disable=SC2086  # one spec a word
  bash ../shared/device/stage.sh pydantic==2.14.4 pydantic-core==2.50.5 annotated-types typing-inspection \
    typing-extensions newton-usd-schemas zarr==3.1.6 numcodecs==0.16.6 donfig google-crc32c \
    rtree coacd==1.0.14 fpsample gymnasium-robotics PyYAML packaging $pins
  "$PY" tools/device_wheels.py .devwhl/wheels
  bundle_wheels
  echo "$pins" > .devwhl/pins.txt
elif [ ! -f .devwhl/part_mib ] || [ "$(cat .devwhl/part_mib)" -gt "$(part_mib_allowed)" ]; then
  bundle_wheels  # the tracked tree has grown past the parts
fi
# Issue 3's lead: a newer Newton / MuJoCo Warp, benchmarked beside the pinned one in one call (device_session's
# bench_env_alt; one call copies .devdata/altwhl to the machine). A failed download leaves that step without wheels,
# not the rest of the lease.
# Session 37 moved the pins to the stack it measured (newton 1.9.0, mujoco-warp 4.1.0, mujoco-core 4.1.0), so there
# is no other stack by default: ALT_SPECS="..." names one.
ALT_SPECS=${ALT_SPECS:-}
if [ -n "$ALT_SPECS" ] && [ "$(cat .devdata/altwhl/specs.txt 2>/dev/null)" != "$ALT_SPECS" ]; then
  part "downloading the alternative Newton wheels ($ALT_SPECS) into .devdata/altwhl"
  rm -rf .devdata/altwhl.tmp && mkdir -p .devdata/altwhl.tmp && python3 -m pip download -q --no-deps \
    --only-binary=:all: --python-version 3.12 --implementation cp --platform manylinux_2_28_x86_64 \
    --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -d .devdata/altwhl.tmp $ALT_SPECS && echo "$ALT_SPECS" > .devdata/altwhl.tmp/specs.txt \
    && rm -rf .devdata/altwhl && mv .devdata/altwhl.tmp .devdata/altwhl \
    || part "the alternative wheels did not download: bench_env_alt has none this lease"
fi
part "archiving HEAD into .devsrc/ugt.tar"
# without docs/results (17 MiB of the tracked tree in session 37, nothing the device runs): the first call carries
# this archive beside the tracked tree, .devdata/slim and libdefault.tgz, and had come within 2.4 MiB of 64 MiB
mkdir -p .devsrc && git archive HEAD -o .devsrc/ugt.tar.tmp -- . ':(exclude)docs/results' \
  && mv .devsrc/ugt.tar.tmp .devsrc/ugt.tar

if [ ! -f .devdata/libdefault.tgz ]; then
  part "building the default library"
  ugt assets build --preset default --out .devdata/libdefault
  tar -czf .devdata/libdefault.tgz.tmp -C .devdata libdefault && mv .devdata/libdefault.tgz.tmp .devdata/libdefault.tgz
fi
# The demo_lease pipeline's 32 objects with that preset's poses (512 train, 500 rollout, 100 eval each), settled
# here on the CPU (10 minutes in session 24, 16 in session 25 on the 11.6-15 cm objects) and shipped inside libdefault.tgz: the lease's poses stage then finds every
# object complete and skips (81 s of session 24's GPU time, 1.4 minutes more teaching), and every lease evaluates
# on the same poses. Stamped with the code and settings they follow from; settled again where those change.
poses_stamp() {
  { sha256sum ugt/sim/poses.py ugt/sim/scene.py .devdata/libdefault/library.json
    "$PY" -c "import json, yaml; print(json.dumps(yaml.safe_load(open('configs/demo_lease.yaml'))['poses'], sort_keys=True))"
    "$PY" -c "import importlib.metadata as m; print(*(m.version(p) for p in ('warp-lang', 'newton', 'mujoco-warp')))"
  } | sha256sum | cut -c1-16
}
[ -d .devdata/libdefault ] || tar -xzf .devdata/libdefault.tgz -C .devdata  # the folder the tarball was packed from
pstamp=$(poses_stamp)
if [ "$(cat .devdata/libdefault.poses.stamp 2>/dev/null)" != "$pstamp" ]; then
  part "settling the demo_lease poses of the pipeline's objects on the CPU (stamp $pstamp)"
  rm -f .devdata/libdefault/poses.json .devdata/libdefault/objects/*/poses.npy
  ids=$("$PY" -c "from pathlib import Path; from ugt.config import load_section; from ugt.pipeline import PipelineConfig, select_objects; c = load_section('configs/demo_lease.yaml', 'pipeline', PipelineConfig); print(' '.join(i for v in select_objects(Path('.devdata/libdefault'), c).values() for i in v))")
  # shellcheck disable=SC2086  # object ids
  ugt poses --library .devdata/libdefault --preset configs/demo_lease.yaml --objects $ids --device cpu --worlds 1112
  tar -czf .devdata/libdefault.tgz.tmp -C .devdata libdefault && mv .devdata/libdefault.tgz.tmp .devdata/libdefault.tgz
  echo "$pstamp" > .devdata/libdefault.poses.stamp
fi
if [ ! -f .devdata/slim/lib64/library.json ]; then
  part "building the 64-object benchmark library"
  ugt assets build --preset default --out .devdata/slim/lib64 --limit 64
fi
part "settling its smoke poses (resumes; finished objects are skipped)"
ugt poses --library .devdata/slim/lib64 --preset smoke

# The cache is only good for the kernel sources it was compiled from: stamp it with a hash of every Python file
# that defines a Warp kernel or function (not this script, which names them, nor bytecode), of warp_aot.py, of
# ugt/sim/scene.py (its geom types and solver options decide which MuJoCo Warp kernels are generated: session 17's
# ground plane needs plane collision kernels) and of the Warp, Newton and MuJoCo Warp versions, and rebuild on a change.
warp_sources_stamp() {
  { { grep -rlZ --include="*.py" -e "@wp.kernel" -e "@wp.func" ugt kernels tools; printf 'tools/warp_aot.py\0ugt/sim/scene.py\0'; } | sort -z | xargs -0 sha256sum
    "$PY" -c "import importlib.metadata as m; print(*(m.version(p) for p in ('warp-lang', 'newton', 'mujoco-warp')))"
  } | sha256sum | cut -c1-16
}
# .devdata/warpcache -> .devdata/warpcache.tgz: the binaries, their .meta and shipped.txt (the list the lease
# compares its cache against), written whole or not at all
pack_cache() {
  (cd .devdata/warpcache && find . -name "*.sm90.cubin" | sort > shipped.txt && \
    find . -name "*.sm90.cubin" -o -name "*.meta" -o -name shipped.txt | tar -czf ../warpcache.tgz.tmp -T -)
  mv .devdata/warpcache.tgz.tmp .devdata/warpcache.tgz
}
stamp=$(warp_sources_stamp)
if [ -f .devdata/warpcache.tgz ] && [ "$(cat .devdata/warpcache.stamp 2>/dev/null)" != "$stamp" ]; then
  part "the sm_90 Warp cache predates these kernel sources (stamp $stamp): rebuilding it"
  rm -f .devdata/warpcache.tgz  # the block below rebuilds it, from an emptied cache folder
fi
if [ ! -f .devdata/warpcache.tgz ]; then
  rm -rf .devdata/warpcache  # modules of older sources would ship beside the current ones
  aot=$(mktemp -d)  # the two workloads' own outputs, discarded
  part "compiling the sm_90 Warp cache: the benchmark's modules"
  "$PY" tools/warp_aot.py --arch 90 --cache .devdata/warpcache --tool tools/bench_env.py -- \
    --library .devdata/slim/lib64 --cases 4x1,4x1/nconmax=48/njmax=240,4x1/cone=pyramidal/njmax=720,4x1/jacobian=dense,4x1/iterations=8/ls_iterations=4,4x1/iterations=6/ls_iterations=3 \
    --steps 3 --physics-steps 3 --profile 1 --device cpu --out "$aot/aot_bench.json"
  teacher=$(ls -d .devdata/policy/*/ 2>/dev/null | head -1 || true)  # none on a fresh checkout: ls fails (set -e)
  if [ -n "$teacher" ]; then  # bench_env_policy's convex-collision variants generate their own ccd kernels
    part "compiling the sm_90 Warp cache: bench_env_policy's variants (teacher $teacher)"
    "$PY" tools/warp_aot.py --arch 90 --cache .devdata/warpcache --tool tools/bench_env.py -- \
      --library .devdata/slim/lib64 --policy "$teacher" --device cpu --out "$aot/aot_policy.json" --profile 1 \
      --cases 2x1,2x1/multiccd=false,2x1/ccd_tolerance=0.0001,2x1/ccd_iterations=12,2x1/jacobian=dense
  fi
  part "compiling the sm_90 Warp cache: the smoke pipeline's modules"
  "$PY" tools/warp_aot.py --arch 90 --cache .devdata/warpcache -- pipeline --preset smoke --vision --out "$aot/run" --device cpu
  rm -rf "$aot"
  pack_cache
  echo "$stamp" > .devdata/warpcache.stamp
fi
# Modules a lease compiled on the GPU machine itself (its warpcache_new.tgz, saved into .devdata/warpcache_new/):
# merged into the cache so that the next lease loads them; only into a cache of the same stamp (the tarball's
# folder name carries the stamp it was compiled against: .devdata/warpcache_new/<stamp>/*.tgz)
new=$(ls .devdata/warpcache_new/"$stamp"/*.tgz 2>/dev/null || true)  # none: nothing to merge (set -e)
if [ -n "$new" ] && [ -f .devdata/warpcache.tgz ]; then
  part "merging $(echo "$new" | wc -l) tarball(s) of device-compiled modules into the sm_90 Warp cache"
  for t in $new; do tar -xzf "$t" -C .devdata/warpcache && mv "$t" "$t.merged"; done
  pack_cache
fi
# The parts must be what recv.sh will check on the device: as many as each manifest says, and together the
# manifest's sha256. A mismatch found here costs nothing; found on the device it costs a lease's calls.
verify_wheel_parts() {
  local n sum have
  read -r n sum < .devwhl/c0/manifest
  have=$(wheel_parts | wc -l)
  # shellcheck disable=SC2046  # one path per part
  if [ "$(cat .devwhl/c[0-9]*/manifest | sort -u | wc -l)" != 1 ] || [ "$have" != "$n" ] \
    || ! cat $(wheel_parts) | sha256sum | grep -q "^$sum "; then
    echo "device_prep: .devwhl's wheel parts do not match their manifest ($have parts, manifest says $n): delete .devwhl and run bash tools/device_prep.sh again" >&2
    exit 1
  fi
}
verify_wheel_parts
# Each call carries the tracked tree beside what it names, 64 MiB in all (a call over it is refused before it runs:
# lease 37 lost a minute re-sending two teacher parts so). The session's first call is the largest.
first_kib=$(( ( $(tracked_bytes) + $(du -cb .devsrc .devdata/slim .devdata/libdefault.tgz | tail -1 | cut -f1) ) / 1024 ))
if [ "$first_kib" -gt $(( 64 * 1024 )) ]; then
  echo "device_prep: the session's first call would carry $((first_kib / 1024)) MiB with the tracked tree, over 64 MiB: shrink docs/results (archive older leases' plots) and run bash tools/device_prep.sh again" >&2
  exit 1
fi
last=$(( $(ls -d .devwhl/c[0-9]* | wc -l) - 1 ))
part "ready: wheel calls .devwhl/c0..c$last (c$last with .devdata/warpcache.tgz), then the session's first call ($((first_kib / 1024)) MiB of 64 with the tracked tree)"
