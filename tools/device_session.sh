#!/usr/bin/env bash
# One GPU lease, as a queue of resumable steps (how docs/results/{teachers,eval_demo,bench_*}.json were made).
#
#   bash tools/device_session.sh [SECONDS]     # on the GPU machine, after ../shared/device/README.md's staging
#   DEADLINE=$(( s + 570 )) bash tools/device_session.sh   # s=$(date +%s) at the call's start: staging counts too
#
# Each call works through the steps below until SECONDS (default 570) are nearly spent; a step that finished
# in an earlier call on the same warm machine is skipped, one cut off by the deadline resumes (every ugt stage
# resumes). The project travels as .devsrc/ugt.tar (`git archive HEAD`, so uncommitted edits stay home) and
# the 64-object benchmark library as .devdata/slim/lib64. Logs and results are packed into $OUT/session.tar.gz.
set -uo pipefail
repo=$(pwd)
deadline=${DEADLINE:-$(( $(date +%s) + ${1:-570} ))}
W=${UGT_DEVICE_WORK:-/tmp/ugtw}
mkdir -p "$W/done" "$W/logs" "$W/results" "${OUT:=/tmp/ugt_out}"
# step / detached_step NAME MIN_SECONDS CMD, end_group PGID, group_alive PGID, warpcache_harvest
source "$repo/tools/device_step.sh" || exit 1
[ -f /tmp/stage/env.sh ] && source /tmp/stage/env.sh  # absent: a local dry run (DEVICE=cpu PRESET=smoke)
PY=${PY:-python3}
DEVICE=${DEVICE:-cuda:0}
# Warp kernels compiled at home for sm_90 (tools/warp_aot.py), sent as .devdata/warpcache.tgz and unpacked into
# /tmp/warpcache by the call before this one; modules it lacks compile here as usual and join it
[ -d /tmp/warpcache ] && export WARP_CACHE_PATH=/tmp/warpcache
export PYTHONUNBUFFERED=1 PYTHONPATH=/tmp/ugtsite:/tmp/site:${PYTHONPATH:-} PYTHONWARNINGS=ignore
# The same environment for a command typed by hand in a lease's last minutes (`source /tmp/ugtw/env.sh && python3
# /tmp/ugtw/src/tools/bench_env.py ...`): session 38 lost two calls finding that the project is importable only
# from /tmp/ugtsite, where pip maps kernels/ to ugt.kernels, not from the unpacked source
{ echo "# written by tools/device_session.sh: the environment its steps run in"
  echo "export PYTHONUNBUFFERED=1 PYTHONWARNINGS=ignore PYTHONPATH=$PYTHONPATH"
  [ -n "${WARP_CACHE_PATH:-}" ] && echo "export WARP_CACHE_PATH=$WARP_CACHE_PATH"; } > "$W/env.sh"

# STOP_DETACHED="pipeline": stop a step still running from an earlier call (it saves, and resumes when next
# started) before this call's work, e.g. to give a lease's last minutes to ONLY=bench_env
for name in ${STOP_DETACHED:-}; do stop_detached "$name"; done
running=$(for f in "$W"/detached/*.pid; do detached_alive "${f%.pid}" && basename "$f" .pid; done 2>/dev/null)
if [ -n "$running" ] && ! cmp -s "$repo/.devsrc/ugt.tar" "$W/ugt.tar"; then  # its code must stay as it started
  echo "device_session: a new .devsrc/ugt.tar, but '$running' still runs (detached) on the installed one: kept that"
elif ! cmp -s "$repo/.devsrc/ugt.tar" "$W/ugt.tar"; then  # (re)install the project when the snapshot changed
  rm -rf "$W/src" /tmp/ugtsite && mkdir -p "$W/src"
  tar -xf "$repo/.devsrc/ugt.tar" -C "$W/src"
  if ! $PY -m pip install -q --no-deps --no-build-isolation --target /tmp/ugtsite "$W/src" >"$W/logs/install.log" 2>&1; then
    tail -5 "$W/logs/install.log"; echo "device_session: installing the project failed (log above)"; exit 1
  fi
  cp "$repo/.devsrc/ugt.tar" "$W/ugt.tar"  # only once installed: a failed install is retried by the next call
  rm -f "$W"/done/*  # a new snapshot re-checks every step (the ugt stages themselves skip finished work)
fi
{ nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "$DEVICE"; } \
  | tee "$W/results/card.txt"
# The host beside the card: in session 34 the same code on an H100 of another host ran its launch-bound loops
# (student, S-Encoder, PPO logging and update) 1.2-2x slower while bench_env's graphed steps agreed within 0.4%.
{ lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1; echo "$(nproc) cores"
  python3 -c 'import time; t = time.perf_counter(); sum(range(10**7)); print("cpu probe (sum of 1e7 ints) %.3f s" % (time.perf_counter() - t))'
} | paste -sd ';' - > "$W/results/host.txt" || true
cd /tmp
ugt() { $PY -m ugt.cli "$@"; }
src=$W/src
run=$W/run
preset=${PRESET:-$src/configs/demo_lease.yaml}
# a preset's name (PRESET=smoke, as a dry run at home passes it) is its file in configs/presets/: TEACH_MINUTES edits a file
[ -f "$preset" ] || [ ! -f "$src/configs/presets/$preset.yaml" ] || preset=$src/configs/presets/$preset.yaml
if [ -n "${PRESET_SET:-}" ]; then  # one variant of the preset, e.g. PRESET_SET="teach.env.reward.lift_cap=0.1"
  # shellcheck disable=SC2086  # KEY=VALUE words
  $PY "$src/tools/preset_set.py" "$preset" $PRESET_SET --out "$W/preset_set.yaml" || exit 1
  preset=$W/preset_set.yaml
fi
if [ -n "${TEACH_MINUTES:-}" ]; then  # a short lease: the same preset with less teaching time
  sed "s/^  max_minutes: [0-9.]*/  max_minutes: $TEACH_MINUTES/" "$preset" > "$W/preset_teach${TEACH_MINUTES}.yaml"
  preset=$W/preset_teach${TEACH_MINUTES}.yaml
fi

export -f ugt
export PY

pack() {
  mkdir -p "$W/results/run"
  if [ -d "$run" ]; then  # the small files that the result files are built from
    (cd "$run" && find teachers -maxdepth 2 \( -name "done.json" -o -name "config.json" -o -name "eval.json" -o -name "calls.jsonl" \) \
       -print0 2>/dev/null | xargs -0 -r cp --parents -t "$W/results/run")
    # by pattern, so that every student, eval and rollout variant (eval_<name>, student_<name>, trajectories_<name>)
    # travels without a list to keep in step (session 28's keepheld was missing from it)
    (cd "$run" && for f in trajectories*/manifest.json trajectories/config.json \
       encoder_[sv]/train.json encoder_[sv]/eval.json encoder_[sv]/log.csv student*/train.json student*/distill.json \
       student*/log.csv eval eval_* library/library.json library/poses.json report.md dagger/dagger.json \
       ; do [ -e "$f" ] && cp -r --parents "$f" "$W/results/run"; done)
  fi
  # which modules the home-built cache lacked (compiled on this machine), and those modules, for home
  [ -d /tmp/warpcache ] && warpcache_harvest /tmp/warpcache "$W/results/warpcache.txt" "$OUT/warpcache_new.tgz"
  if [ -d "$W/smoke" ]; then  # the smoke run's records (stage results, reports), not its checkpoints or data
    mkdir -p "$W/results/smoke"
    (cd "$W/smoke" && find . -maxdepth 3 \( -name "eval.json" -o -name "report.md" -o -name "done.json" \
       -o -name "train.json" -o -name "manifest.json" \) -print0 | xargs -0 -r cp --parents -t "$W/results/smoke")
  fi
  tar -czf "$OUT/session.tar.gz" -C "$W" results logs
  # the teachers' TensorBoard curves (success and every reward term per iteration: is a failing teacher still
  # learning?), apart from session.tar.gz so that a long run's curves cannot push it over the 16 MB a file
  if [ -d "$run/teachers" ]; then
    (cd "$run" && find teachers -maxdepth 2 -name "events.out.tfevents*" -print0 \
       | tar -czf "$OUT/teacher_curves.tar.gz" --null -T -)
  fi
  # teachers as actor-only folders, one file teacher_<id>.tar each (config.json, done.json, model_<it>.pt with the
  # actor alone: a teachers folder that teach eval, rollout and dagger read; ~8.5 MB at paper size):
  # TEACHERS_HOME=ends (default) the best and the worst, for studying at home what a grasp does
  # (tools/bench_env.py --policy, tools/constraint_rows.py) and what a failing teacher does instead;
  # TEACHERS_HOME=all every finished teacher, best first, as many as this call's $OUT can still bring back
  # (8 files, 64 MiB), the rest in the next calls (`ONLY=pack` calls run no step). Session 21's four actors and
  # their configs beside the three archives made 11 files, and session.tar.gz stayed behind: hence the count.
  # Not with TEACHERS_FROM: those teachers came from home (session 28's dry run packed them again).
  if [ -f "$run/teachers/eval.json" ] && [ -z "${TEACHERS_FROM:-}" ]; then
    $PY "$src/tools/pack_actors.py" --teachers "$run/teachers" --out "$OUT" --sent "$W/actors_sent.txt" \
      --which "${TEACHERS_HOME:-ends}" --scratch "$W/actors" || echo "device_session: packing the teachers failed"
  fi
  out_within_limit "$OUT" 8
  ls -la "$OUT"
}
step_pid=
trap pack EXIT
# killed from outside (the call's limit): stop the running step too, or it runs on into the next call
trap '[ -n "$step_pid" ] && { kill -TERM -- -"$step_pid" 2>/dev/null; end_group "$step_pid"; }; exit 143' TERM INT

# A library built at home (.devdata/libdefault.tgz: `ugt assets build --preset default`, and since session 24 the
# demo_lease poses of the pipeline's objects settled on the CPU, tools/device_prep.sh) saves the lease the
# CPU-bound build and the poses stage (81 s in session 24); the pipeline finds both complete and skips them.
if [ ! -d "$run/library" ] && [ -f "$repo/.devdata/libdefault.tgz" ]; then
  mkdir -p "$run" && tar -xzf "$repo/.devdata/libdefault.tgz" -C "$run" && mv "$run/libdefault" "$run/library"
fi
# TEACHERS_FROM=DIR: teachers trained in an earlier lease and brought home (TEACHERS_HOME=all), carried back in
# as teacher_<id>.tar files (tools/stage_teachers.py: .devteach/c0..cN, one call each, into DIR): unpacked as the
# run's teachers, which the pipeline's teach stage finds finished (done.json) and skips, so the lease's minutes go
# to rollouts and students. Only into a run without teachers: a run's own are never overwritten.
if [ -n "${TEACHERS_FROM:-}" ] && [ ! -d "$run/teachers" ]; then
  mkdir -p "$run/teachers.in" && for t in "$TEACHERS_FROM"/teacher_*.tar; do
    [ -f "$t" ] || { echo "device_session: no teacher_*.tar in TEACHERS_FROM=$TEACHERS_FROM; copy the staged parts there"; exit 1; }
    tar -xf "$t" -C "$run/teachers.in" || { echo "device_session: $t does not unpack; re-stage the teachers"; exit 1; }
  done && mv "$run/teachers.in" "$run/teachers" && echo "TEACHERS_FROM: $(ls "$run/teachers" | wc -l) teachers from $TEACHERS_FROM"
fi
# the results say that this lease evaluated those teachers but did not train them (session_results: teachers_reeval.json)
if [ -n "${TEACHERS_FROM:-}" ]; then echo "$TEACHERS_FROM" > "$W/results/teachers_from.txt"; fi
# 1. the environment at 16,384 worlds under random actions, each case with its kernel profile: the default, then
#    variants that each test one reason why the physics is slow: half-sized contact and row buffers (kernels that
#    launch a thread per allocated row; below what grasps need, logs/constraint_rows_cpu.log: a cost, not a
#    setting), the dense constraint Jacobian (MuJoCo Warp's auto goes sparse above 32 dofs; the scene has 34)
#    and a pyramidal cone (2 (condim - 1) rows a contact:
#    njmax 720). Session 3's cap of 20 iterations was no faster: the loop, the slowest world's count, stays near
#    15 a substep; caps of 8 and 6 bind (BENCH_CASES=...,16384x1/iterations=8/ls_iterations=4; solver_loop in
#    each case). First in the lease: it compiles MuJoCo Warp's kernels that the pipeline reuses. (64 objects and multiccd off were measured in session 4.)
lib64=$W/lib64
[ -d "$lib64" ] || cp -r "$repo/.devdata/slim/lib64" "$lib64"
step poses64 60 "ugt poses --library $lib64 --preset smoke --device $DEVICE --worlds 4096" || true
# bench_env.py on the 64-object library: CASES into results/OUT, as bench_env, bench_env_more and bench_env_alt run it
bench_env_cmd() {
  echo "$PY $src/tools/bench_env.py --library $lib64 --cases $1 --steps ${BENCH_STEPS:-1000} \
--profile ${PROFILE_STEPS:-20} --device $DEVICE --out $W/results/$2"
}
step bench_env 200 "$(bench_env_cmd "${BENCH_CASES:-16384x1,16384x1/jacobian=dense,16384x1/nconmax=48/njmax=240,16384x1/cone=pyramidal/njmax=720}" \
   bench_env.json) ${BENCH_MJX:+--mjx $BENCH_MJX}" || true
# (BENCH_MJX=4096: the MJX peer, tools/peer_mjx.py on the machine's JAX with the staged mujoco-mjx, timed after the
#  cases at that many worlds; name a WORLDSx1 case of the same count in BENCH_CASES for ours beside it)
# 1''. ONLY naming bench_env_more: more cases on the same machine after bench_env has run (BENCH_MORE_CASES, e.g. a
#      lease's last minutes: session 38 typed `capture_step` on an H100 by hand and appended it at home), written as
#      bench_env_more.json, which session_results appends to bench_env.json as a run of its own
if [[ " ${ONLY:-} " == *" bench_env_more "* ]]; then
  step bench_env_more 120 "$(bench_env_cmd "${BENCH_MORE_CASES:-16384x1}" bench_env_more.json)" || true
fi
# 1'. ONLY naming bench_env_alt: bench_env's cases (BENCH_ALT_CASES, default BENCH_CASES or 16384x1) under another Newton and
#     MuJoCo Warp (issue 3's lead: newton 1.9.0 with mujoco-warp and mujoco-core 4.1.0, which pass the suite at home,
#     logs/newton19_upgrade_probe_cpu.log), in the same call as bench_env on the pinned ones so that the two compare
#     on one card. The wheels come by their own call (.devdata/altwhl, tools/device_prep.sh) into ALT_WHEELS; they
#     install into /tmp/site_alt, first on PYTHONPATH for this step alone, with a Warp cache of their own (the
#     home cache is the pinned versions': these kernels compile here, a few minutes, outside the timed steps).
if [[ " ${ONLY:-} " == *" bench_env_alt "* ]]; then
  alt_cases=${BENCH_ALT_CASES:-${BENCH_CASES:-16384x1}}
  step bench_env_alt 300 "set -e; alt=\${ALT_WHEELS:-/tmp/alt_wheels}; ls \$alt/*.whl > /dev/null; \
     [ -f /tmp/site_alt/.installed ] || { rm -rf /tmp/site_alt && $PY -m pip install -q --no-index --no-deps \
       --no-compile --target /tmp/site_alt \$alt/*.whl && touch /tmp/site_alt/.installed; }; \
     PYTHONPATH=/tmp/site_alt\${PYTHONPATH:+:\$PYTHONPATH} WARP_CACHE_PATH=/tmp/warpcache_alt \
     $(bench_env_cmd "$alt_cases" bench_env_alt.json)" || true
fi
# 1a. the same physics under grasps without a trained teacher: the scripted top-down grasp (bench_env --scripted)
#     closes on the bowl (16 convex pieces; 18 contacts a world on the CPU against the bowl teacher's 24.6 in
#     session 17, 6 of 16 worlds at the goal), so the solver sees the contact-rich states that
#     the convex collision's knobs (multiccd, GJK/EPA tolerance and iterations) and the dense Jacobian act on;
#     only where ONLY names it (a lease too short for teachers and bench_env_policy)
if [[ " ${ONLY:-} " == *" bench_env_scripted "* ]]; then
  step bench_env_scripted 240 "$PY $src/tools/bench_env.py --library $lib64 --scripted --object ${BENCH_SCRIPTED_OBJECT:-bowl_000} --cases \
     ${BENCH_SCRIPTED_CASES:-16384x1,16384x1/jacobian=dense,16384x1/multiccd=false,16384x1/ccd_tolerance=0.0001,16384x1/ccd_iterations=12} \
     --profile ${PROFILE_STEPS:-20} --device $DEVICE --out $W/results/bench_env_scripted.json" || true
fi
# 1b. every stage on the GPU at smoke size, the vision branch included (its numbers mean nothing): the GPU code
#     paths of a lease too short for the demo pipeline's vision branch; only where ONLY names it (a full lease's
#     pipeline runs the vision branch at demo size)
if [[ " ${ONLY:-} " == *" smoke_gpu "* ]]; then
  if [ ! -d "$W/smoke/library" ] && [ -f "$repo/.devdata/libdefault.tgz" ]; then
    mkdir -p "$W/smoke" && tar -xzf "$repo/.devdata/libdefault.tgz" -C "$W/smoke" && mv "$W/smoke/libdefault" "$W/smoke/library"
    rm -f "$W/smoke/library/poses.json" "$W/smoke/library"/objects/*/poses.npy  # demo_lease's counts, not smoke's
  fi
  step smoke_gpu 120 "ugt pipeline --preset smoke --vision --out $W/smoke --device $DEVICE" || true
  # the teachers' resume path on the GPU (checkpoints load onto the CPU first, then move): 2 iterations, then
  # on to 4 with --resume; done.json must say resumed_from 2 (the CPU tests cover the same on the CPU)
  [ -f "$W/done/smoke_gpu" ] && ONLY="${ONLY:+$ONLY teach_resume}" step teach_resume 60 "set -o pipefail; ugt teach --library $W/smoke/library --objects box_000 \
     cylinder_000 --out $W/teach_resume --preset smoke --iterations 2 --device $DEVICE && ugt teach --library \
     $W/smoke/library --objects box_000 cylinder_000 --out $W/teach_resume --preset smoke --iterations 4 --resume \
     --device $DEVICE && $PY -c \"import json, sys; d = [json.load(open(f'$W/teach_resume/{o}/done.json')) for o in \
     ('box_000', 'cylinder_000')]; print(json.dumps(d)); sys.exit(0 if all(r['resumed_from'] == 2 and r['iterations'] == 4 \
     and r['device'].split(':')[0] == '${DEVICE%%:*}' and r['losses_finite'] for r in d) else 1)\" | tee $W/results/teach_resume_gpu.json" || true
fi
# 2. the demo pipeline (hand, library, poses, 16 teachers, teacher eval, rollout, S-Encoder, student K=12, eval,
#    then the vision branch: vision rollout, V-Encoder, vision student, vision eval)
# PIPELINE_ARGS: extra pipeline flags, e.g. --no-vision (a lease that spends the vision branch's ~480 s on
# teaching and the K = 0 student instead)
# DETACH=1 (the default where the calls run as root, whose session-leader processes the machine keeps between
# calls): the pipeline runs on across calls in its own session (device_step.sh's detached_step) instead of being
# stopped at each call's deadline and resumed by the next; while it runs, a call does nothing else and returns
# at its deadline. DETACH=0: stopped and resumed, as before session 19.
: "${DETACH:=$([ "$(id -u)" = 0 ] && echo 1 || echo 0)}"
echo "DETACH=$DETACH (uid $(id -u))"
pipeline="ugt pipeline --preset $preset --out $run --device $DEVICE ${PIPELINE_ARGS:-}"
if [ "$DETACH" = 1 ]; then
  detached_step pipeline 120 "$pipeline"
  [ $? -eq 75 ] && exit 0  # still running: no other GPU work beside it (the EXIT trap packs what there is)
else
  step pipeline 120 "$pipeline" || true
fi
# 3. the env in the states a trained teacher drives (contacts load the solver; random actions barely touch the
#     object): the best teacher of the pipeline's teach eval, and where each step's GPU time goes (--profile:
#     kernel by kernel, summed by module). Session 17 found the convex collision at 66% of a step under the bowl
#     teacher (the solver-iteration cap changed nothing), so the variants are the convex collision's knobs:
#     multiccd off, a looser GJK/EPA tolerance, fewer GJK/EPA iterations; each case's closed-loop success says
#     whether the teacher still grasps under it
policy=
if [ -f "$run/teachers/eval.json" ]; then
  best=$($PY -c "import json; d = json.load(open('$run/teachers/eval.json'))['objects']; print(max(d, key=lambda k: d[k]['success_rate']))")
  policy=$run/teachers/$best policy_lib=$run/library
elif [ -n "$(ls "$repo/.devdata/policy" 2>/dev/null)" ]; then
  # no pipeline run on this machine (a short lease): a teacher of an earlier lease carried from home
  # (.devdata/policy/<id>: its config.json and actor checkpoint) drives its object in the 64-object library
  policy=$repo/.devdata/policy/$(ls "$repo/.devdata/policy" | head -1) policy_lib=$lib64
fi
[ -n "$policy" ] && step bench_env_policy 240 "$PY $src/tools/bench_env.py --library $policy_lib --policy $policy --cases \
   ${BENCH_POLICY_CASES:-16384x1,16384x1/multiccd=false,16384x1/ccd_tolerance=0.0001,16384x1/ccd_iterations=12,16384x1/jacobian=dense} --profile ${PROFILE_STEPS:-20} \
   --device $DEVICE --out $W/results/bench_env_policy.json" || true
# 3b. the MLP-only baseline (K = 0) on the same trajectories, S-Encoder and eval poses (once the state eval is
#    in: a vision branch still running or failed does not hold it back); after the env benchmarks, which this
#    lease needs more (session 4 measured K = 0 beside K = 12)
if [ -f "$run/eval/eval.json" ]; then
  objs=$($PY -c "from pathlib import Path; from ugt.config import load_section; from ugt.pipeline import PipelineConfig, evaluated_objects, select_objects; c = load_section('$preset', 'pipeline', PipelineConfig); print(' '.join(evaluated_objects(select_objects(Path('$run/library'), c), Path('$run/trajectories'))[0]))")
  step distill_k0 90 "ugt distill --store $run/trajectories --library $run/library --s-encoder $run/encoder_s \
     --out $run/student_k0 --preset $preset --blocks 0 --no-progress \$( [ -f $run/student_k0/checkpoint.pt ] && echo --resume ) --device $DEVICE" || true
  [ -f "$W/done/distill_k0" ] && step eval_k0 60 "ugt eval --library $run/library --teachers $run/teachers --policy student:$run/student_k0 \
     --s-encoder $run/encoder_s --out $run/eval_k0 --preset $preset --no-progress --device $DEVICE --objects $objs" || true
  # 3c. STUDENT_SEEDS="1 2": both students again per seed (`ugt distill --seed`: another initialisation and data
  #     order; the same trajectories, S-Encoder and eval poses), so that K = 12 against K = 0 is not one seed's
  #     draw (session 17's held-out splits split 3-4 and 4-4). About 170 s a seed for both at demo_lease size.
  for sd in ${STUDENT_SEEDS:-}; do
    [ -f "$W/done/eval_k0" ] || break
    for sfx in "" _k0; do
      name=seed${sd}${sfx:-_k12} folder=student${sfx}_seed$sd
      ONLY="${ONLY:+$ONLY ${name}_distill}" step ${name}_distill 90 "ugt distill --store $run/trajectories --library $run/library \
         --s-encoder $run/encoder_s --out $run/$folder --preset $preset ${sfx:+--blocks 0} --seed $sd --no-progress \
         \$( [ -f $run/$folder/checkpoint.pt ] && echo --resume ) --device $DEVICE" || true
      [ -f "$W/done/${name}_distill" ] && ONLY="${ONLY:+$ONLY ${name}_eval}" step ${name}_eval 60 "ugt eval --library $run/library --teachers $run/teachers \
         --policy student:$run/$folder --s-encoder $run/encoder_s --out $run/eval${sfx}_seed$sd --preset $preset --no-progress \
         --device $DEVICE --objects $objs" || true
    done
  done
  # 3d. ONLY naming long: a K = 12 trained LONG_EPOCHS passes over the pipeline's own store (default 100, the
  #     paper's, twice demo_lease's 50), or LONG_STEPS steps where that is set, with the same S-Encoder and eval
  #     poses: does a student trained longer hold? (Session 28: 44% of its teachers' hold at 49 passes, 12% at
  #     16.) About 280 s for 100 passes over session 28's store (135 s for its 4,500 steps) and 45 s for the eval.
  #     A preset that sets student.steps (smoke) takes LONG_STEPS: preset_set refuses epochs beside steps.
  long_set="student.epochs=${LONG_EPOCHS:-100}"
  [ -n "${LONG_STEPS:-}" ] && long_set="student.epochs=null student.steps=$LONG_STEPS"
  if [[ " ${ONLY:-} " == *" long "* ]] && \
     $PY "$src/tools/preset_set.py" "$preset" $long_set --out "$W/preset_long.yaml" > /dev/null; then
    ONLY="$ONLY long_distill" step long_distill 330 "ugt distill --store $run/trajectories --library $run/library \
       --s-encoder $run/encoder_s --out $run/student_long --preset $W/preset_long.yaml --no-progress \
       \$( [ -f $run/student_long/checkpoint.pt ] && echo --resume ) --device $DEVICE" || true
    [ -f "$W/done/long_distill" ] && ONLY="$ONLY long_eval" step long_eval 60 "ugt eval --library $run/library --teachers $run/teachers \
       --policy student:$run/student_long --s-encoder $run/encoder_s --out $run/eval_long --preset $W/preset_long.yaml \
       --no-progress --device $DEVICE --objects $objs" || true
  fi
  # 3d''. ONLY naming evalset: the K = 12 checkpoint evaluated again on the same poses, under the preset with
  #     EVAL_SET's keys on top (e.g. EVAL_SET=env.scene.iterations=6 beside PRESET_SET's 5 / 3): session 36's
  #     student, on 5 / 3 teachers and evaluated under 5 / 3, held less than any before; does it hold under 6 / 3
  #     (then the evaluation's physics is the cause) or not (then what it learnt is)? eval_set; evalset_vs_k12.
  if [[ " ${ONLY:-} " == *" evalset "* ]] && [ -n "${EVAL_SET:-}" ] && \
     $PY "$src/tools/preset_set.py" "$preset" $EVAL_SET --out "$W/preset_evalset.yaml" > /dev/null; then
    ONLY="$ONLY evalset_eval" step evalset_eval 60 "ugt eval --library $run/library --teachers $run/teachers \
       --policy student:$run/student --s-encoder $run/encoder_s --out $run/eval_set --preset $W/preset_evalset.yaml \
       --no-progress --device $DEVICE --objects $objs" || true
  fi
  # 3d'. ONLY naming dagger: the paper's DAgger baseline (online distillation of the same teachers into one MLP
  #     student through rsl-rl's DistillationRunner, with the S-Encoder feature as the transformer gets it) on
  #     the objects the pipeline rolled out, DAGGER_WORLDS (default 256) worlds each for DAGGER_ITERATIONS
  #     (default 300) updates, then the same eval as the students; session_results writes dagger_vs_k12 (the
  #     paper, 400 objects: DAgger 88.2% against the offline transformer's 92.5%). Session 29 (H100): 1.37 s an
  #     iteration at 14 objects, so 300 take about 415 s beside the env build; its call's deadline cut it at 132
  #     and it lost the 32 since its last periodic save. Since then a TERM checkpoints the iteration in progress
  #     (ugt.teachers.stop), so a call of 120 s or more adds its iterations and the next call resumes.
  if [[ " ${ONLY:-} " == *" dagger "* ]] && [ -f "$run/trajectories/manifest.json" ]; then
    dagger_objs=$($PY -c "import json; print(' '.join(sorted(json.load(open('$run/trajectories/manifest.json'))['objects'])))")
    # A gradient step every DAGGER_GRADIENT_LENGTH (default 4) of an iteration's 24 collected steps: 6 Adam steps an
    # iteration, 1,800 in 300, where one a whole iteration (DaggerConfig's default) gave 300 against the offline
    # students' 4,585: a baseline starved of updates would say nothing about online against offline
    # DAGGER_SEED: another replicate (the student's initialisation and the worlds' draws; DaggerConfig.seed)
    printf 'gradient_length: %s\nseed: %s\n' "${DAGGER_GRADIENT_LENGTH:-4}" "${DAGGER_SEED:-0}" > "$W/dagger_config.yaml"
    ONLY="$ONLY dagger_train" step dagger_train 120 "ugt dagger --library $run/library --teachers $run/teachers \
       --objects $dagger_objs --out $run/dagger --s-encoder $run/encoder_s --iterations ${DAGGER_ITERATIONS:-300} \
       --worlds ${DAGGER_WORLDS:-256} --config $W/dagger_config.yaml --device $DEVICE" || true
    [ -f "$W/done/dagger_train" ] && ONLY="$ONLY dagger_eval" step dagger_eval 60 "ugt eval --library $run/library \
       --teachers $run/teachers --policy dagger:$run/dagger --out $run/eval_dagger --preset $preset --no-progress \
       --device $DEVICE --objects $objs" || true
  fi
  # 3e. A rollout variant: the objects the pipeline rolled out (the same rollout poses) rolled out again under
  #     other rollout keys, a K = 12 student on that store and its eval, so that the setting is measured against
  #     the preset's in one run on one card. ONLY naming trim60: the paper's trim (first success + 60; session
  #     22's students, on it, held in about 1%); naming noise: rollout.action_noise=$NOISE (default 0.1; DART,
  #     session 23's handover probe: docs/results/logs/student_handover_bowl_lease23_cpu.log); naming keepheld:
  #     rollout.keep=held, only episodes whose object is still at the goal at the end (session 28's teachers held
  #     in 25%, and 95% of the bottle's kept trajectories left the goal early: does a student shown only holds hold?).
  rollout_variant() {  # rollout_variant NAME KEY=VALUE...
    local name=$1; shift
    $PY "$src/tools/preset_set.py" "$preset" "$@" --out "$W/preset_$name.yaml" > /dev/null || return 0
    local rolled
    rolled=$($PY -c "import json; print(' '.join(sorted(json.load(open('$run/trajectories/manifest.json'))['objects'])))")
    # an object short of M (a weak teacher) makes rollout exit 1 as in the pipeline; the step needs the store
    ONLY="$ONLY ${name}_rollout" step ${name}_rollout 60 "ugt rollout --library $run/library --teachers $run/teachers \
       --store $run/trajectories_$name --preset $W/preset_$name.yaml --objects $rolled --device $DEVICE \
       || [ -f $run/trajectories_$name/manifest.json ]" || true
    [ -f "$W/done/${name}_rollout" ] && ONLY="$ONLY ${name}_distill" step ${name}_distill 120 "ugt distill \
       --store $run/trajectories_$name --library $run/library --s-encoder $run/encoder_s --out $run/student_$name \
       --preset $W/preset_$name.yaml --no-progress \$( [ -f $run/student_$name/checkpoint.pt ] && echo --resume ) \
       --device $DEVICE" || true
    [ -f "$W/done/${name}_distill" ] && ONLY="$ONLY ${name}_eval" step ${name}_eval 60 "ugt eval --library $run/library --teachers $run/teachers \
       --policy student:$run/student_$name --s-encoder $run/encoder_s --out $run/eval_$name \
       --preset $W/preset_$name.yaml --no-progress --device $DEVICE --objects $objs" || true
  }
  # 3e'. ONLY naming daggerround: one DAgger round for the K = 12 student, as `ugt pipeline` runs it with
  #     pipeline.dagger_rounds: 1 on this run (its finished stages resume as done, its eval re-runs): the student
  #     acts from the same rollout poses while each world's teacher labels every state it visits (every episode the
  #     guard did not cut, whole; trajectories_dagger1), a K = 12 trained on from its weights over both stores
  #     (student_dagger1, DAGGER_ROUND_EPOCHS passes, default 25: about the first student's steps again, the two
  #     stores holding about twice its data) and its eval (eval_dagger1). The students reach their teachers' success
  #     but hold 26-44% of their hold (sessions 28, 29): does training on the teachers' labels of the student's own
  #     states close that? DAGGER_TEACHER_MIX=B: DAgger's beta (rollout.teacher_mix; default 0, the student alone)
  dagger_round() {
    $PY "$src/tools/preset_set.py" "$preset" pipeline.dagger_rounds=1 \
      pipeline.dagger_round_epochs="${DAGGER_ROUND_EPOCHS:-25}" ${DAGGER_TEACHER_MIX:+rollout.teacher_mix=$DAGGER_TEACHER_MIX} \
      --out "$W/preset_daggerround.yaml" > /dev/null || return 0
    ONLY="$ONLY daggerround" step daggerround 240 "ugt pipeline --preset $W/preset_daggerround.yaml --out $run \
       --device $DEVICE --no-vision" || true
  }
  # after the K = 0 pair where this call runs it (ONLY naming eval_k0)
  if { [ -f "$W/done/eval_k0" ] || [[ " ${ONLY:-} " != *" eval_k0 "* ]]; } && [ -f "$run/trajectories/manifest.json" ]; then
    [[ " ${ONLY:-} " == *" trim60 "* ]] && rollout_variant trim60 rollout.trim_after_success=60
    [[ " ${ONLY:-} " == *" noise "* ]] && rollout_variant noise rollout.action_noise="${NOISE:-0.1}"
    [[ " ${ONLY:-} " == *" keepheld "* ]] && rollout_variant keepheld rollout.keep=held
    [[ " ${ONLY:-} " == *" daggerround "* ]] && [ -f "$run/student/checkpoint.pt" ] && dagger_round
  fi
fi
# 3e. the student's two data paths on one synthetic store of the demo pipeline's size (tools/bench_distill.py):
#     resident (session 26's default where a store fits) against streamed, and resident with CUDA graphs
#     (student.compile_mode: reduce-overhead) in the same training loop, K = 12 at demo_lease's batch, compiled,
#     400 steps each; no teachers needed. Session 29 (H100): its resident case alone took 148 s, since the
#     preset's 50 passes (6,015 steps) won over the 400 steps, a bug since mended; 400 steps at its 22 ms plus a
#     compile of about 40 s make about 50 s a case, so about 180 s for the three (an estimate).
#     BENCH_DISTILL_ARGS (e.g. "--train-steps 200") shortens it for a lease's last minutes
step bench_distill 180 "$PY $src/tools/bench_distill.py --device $DEVICE ${BENCH_DISTILL_ARGS:-} --out $W/results/bench_distill.json" || true
# 3f. the K = 12 student's training step at the demo presets' batch (2,048) and at 8,192, compiled in torch.compile's
#     default mode and with CUDA graphs (reduce-overhead; student.compile_mode): session 28's students took 28-38 ms
#     a step at 2,048 on an H200, launch-bound. Four compiles, about 200 s (an estimate)
step bench_student 240 "$PY $src/tools/bench_student.py --batch 2048,8192 --cases ours-broadcast --compile --only-compiled \
   --compile-modes default,reduce-overhead --iters 50 --device $DEVICE --out $W/results/bench_student.json" || true
# 4. the PPO update of 16 teachers (paper network, 1,024 worlds each): 16 rsl-rl updates vs one batched update
step bench_ppo 60 "$PY $src/tools/bench_ppo_update.py --k 16 --worlds 1024 --device $DEVICE \
   --out $W/results/bench_ppo_update.json" || true
# 5. teachers per GPU-hour: K = 16 together against one by one (2 timed, scaled to 16), the paper's network
step bench_teachers 130 "$PY $src/tools/bench_teachers.py --k 16 --worlds 1024 --iterations 3 --steps 16 \
   --episode-length 200 --hidden 1024 1024 512 512 --one-by-one 2 --device $DEVICE --out $W/results/bench_teachers.json" || true
# 6. partial clouds per second: 4,096 worlds x 5 cameras
step bench_camera 60 "$PY $src/tools/bench_camera.py --worlds 1024 4096 --resolution 128 256 --device $DEVICE \
   --out $W/results/bench_camera.json" || true
# 7. the trajectory reader on this machine's CPUs (the student's data loader feeds the GPU from them)
step bench_reader 60 "$PY $src/tools/bench_reader.py --workers 0 4 8 --out $W/results/bench_reader_gpuhost.json" || true
cat "$W/logs/steps.txt"
