# step, detached_step, stop_detached, end_group and warpcache_harvest (and their helpers) for tools/device_session.sh (sourced;
# tests/test_device_step.py runs them alone).
# They read W (the work folder: logs/, done/), deadline (epoch seconds), ONLY and TAIL, and set step_pid.
STOP_GRACE=${STOP_GRACE:-30}  # seconds a stopped step has to save its work (16 teachers' checkpoints)
group_alive() {  # group_alive PGID: a process of that group still runs (zombies do not count: an orphan's
  # parent may be a PID 1 that never reaps, and kill -0 succeeds on a zombie)
  if command -v ps >/dev/null; then
    ps -eo pgid=,stat= | awk -v g="$1" '$1 == g && $2 !~ /^Z/ { found = 1 } END { exit !found }'
  else
    kill -0 -- -"$1" 2>/dev/null
  fi
}
end_group() {  # end_group PGID: wait up to STOP_GRACE s for the group's processes to exit, then KILL the rest
  local g=0
  while group_alive "$1" && [ "$g" -lt "$STOP_GRACE" ]; do sleep 1; g=$(( g + 1 )); done
  if group_alive "$1"; then
    echo "device_session: step still running $STOP_GRACE s after its stop signal: killed" >&2
    kill -KILL -- -"$1" 2>/dev/null
  fi
}
step() {  # step NAME MIN_SECONDS CMD...: run CMD unless done; give up when fewer than MIN_SECONDS are left
  local name=$1 need=$2; shift 2
  [ -z "${ONLY:-}" ] || [[ " $ONLY " == *" $name "* ]] || return 0  # ONLY="a b": just those steps
  [ -f "$W/done/$name" ] && { echo "skip $name (done)"; return 0; }
  local left=$(( deadline - $(date +%s) ))
  if [ "$left" -lt "$need" ]; then echo "defer $name: $left s left, needs $need"; return 1; fi
  echo "=== $name ($left s left) $(date +%T)"
  local t0=$(date +%s)
  # in the background so that a TERM to this script can end the step's process group (timeout leads it).
  # timeout's TERM ends its child bash at once, and timeout returns then, while a teacher inside goes on to
  # finish its iteration and checkpoint (ugt.teachers.stop): session 16's first call returned, and its
  # teachers were killed mid-save (7 of 16 had saved iteration 240, 9 only 220). So the TERM comes STOP_GRACE
  # seconds before the deadline, and the step ends when its whole process group has (a command bash runs by
  # exec is timeout's own child, which --kill-after ends).
  timeout --kill-after="$STOP_GRACE" $(( left - 5 - STOP_GRACE )) bash -c "$*" >>"$W/logs/$name.log" 2>&1 &
  step_pid=$!
  wait "$step_pid"
  local rc=$?
  end_group "$step_pid"
  step_pid=
  finish_step "$name" "$rc" "$t0"
}
finish_step() {  # finish_step NAME RC START: the step's line in steps.txt, its log's tail, done/NAME where RC is 0
  echo "$1 rc=$2 $(( $(date +%s) - $3 )) s" | tee -a "$W/logs/steps.txt"
  grep -v "^Module\|^Warp\|it/s\]" "$W/logs/$1.log" | tail -n "${TAIL:-6}"
  [ "$2" -eq 0 ] && touch "$W/done/$1"
  return "$2"
}
detached_alive() {  # detached_alive PREFIX: the detached step whose files start PREFIX ($W/detached/NAME) still runs
  [ -f "$1.pid" ] && group_alive "$(cat "$1.pid")"
}
detached_step() {  # detached_step NAME MIN_SECONDS CMD...: CMD in a process session of its own (setsid), which the
  # device machine keeps running after a call returns, until the machine goes back (../shared/device README: a
  # command's other processes are killed when it returns). So a step longer than one call (the demo pipeline's
  # teachers) runs on across calls instead of being stopped and resumed by each: session 18 spent 87 s of a
  # 538-s call outside the teachers' loop, rebuilding the env and reloading 16 teachers, and every resume dipped
  # the curves. The call that starts it and each later call wait for it until their deadline; the call that
  # sees it end records it as `step` does. Returns its exit code once it has ended, 1 when deferred, and 75
  # while it still runs at the deadline: the caller then ends its call, so that no other GPU work runs beside
  # it. A process gone without its exit code (killed with the machine's user, say) is started again: every
  # ugt stage resumes.
  local name=$1 need=$2; shift 2
  [ -z "${ONLY:-}" ] || [[ " $ONLY " == *" $name "* ]] || return 0
  [ -f "$W/done/$name" ] && { echo "skip $name (done)"; return 0; }
  local d=$W/detached/$name
  mkdir -p "$W/detached"
  if [ -f "$d.rc" ]; then
    echo "=== $name ended between calls"
  elif detached_alive "$d"; then
    echo "=== $name still running (detached, $(( $(date +%s) - $(cat "$d.start") )) s so far); waiting $(date +%T)"
  else
    [ -f "$d.pid" ] && echo "$name: its detached process is gone without an exit code: starting it again"
    local left=$(( deadline - $(date +%s) ))
    if [ "$left" -lt "$need" ]; then echo "defer $name: $left s left, needs $need"; return 1; fi
    echo "=== $name ($left s left, detached) $(date +%T)"
    rm -f "$d.pid" "$d.rc"
    [ -f "$d.start" ] || date +%s > "$d.start"  # a restart keeps the first start: steps.txt gives the whole span
    # bash's $$ inside is the session leader, whose process group is the whole step; CMD in a subshell, so that
    # even its `exit` leaves the exit code behind
    setsid bash -c "echo \$\$ > '$d.pid.tmp' && mv '$d.pid.tmp' '$d.pid'; ( $* ); echo \$? > '$d.rc.tmp'; mv '$d.rc.tmp' '$d.rc'" \
      >>"$W/logs/$name.log" 2>&1 < /dev/null &
    local t=0
    while [ ! -f "$d.pid" ] && [ "$t" -lt 50 ]; do sleep 0.1; t=$(( t + 1 )); done
  fi
  while [ ! -f "$d.rc" ] && detached_alive "$d" && [ "$(date +%s)" -lt $(( deadline - 5 )) ]; do
    sleep "${DETACHED_POLL_S:-2}"
  done
  if [ ! -f "$d.rc" ]; then
    if detached_alive "$d"; then
      echo "$name still running at this call's deadline: it goes on, detached, into the next call"
      return 75
    fi
    sleep 0.5; [ -f "$d.rc" ] || { echo "$name: its detached process ended without an exit code"; rm -f "$d.pid"; return 1; }
  fi
  local rc start
  rc=$(cat "$d.rc") start=$(cat "$d.start")
  rm -f "$d.pid" "$d.rc" "$d.start"
  finish_step "$name" "$rc" "$start"
}
stop_detached() {  # stop_detached NAME: TERM a detached step's process group, wait STOP_GRACE s for it to save (the
  # teachers checkpoint on TERM), then KILL what is left; the next detached_step of NAME starts it again, and it
  # resumes. For a lease that must turn to other work while the pipeline still runs (STOP_DETACHED=pipeline).
  local d=$W/detached/$1
  if detached_alive "$d"; then
    echo "stopping the detached $1 (process group $(cat "$d.pid")) $(date +%T)"
    kill -TERM -- -"$(cat "$d.pid")" 2>/dev/null
    end_group "$(cat "$d.pid")"
  fi
}
warpcache_harvest() {  # warpcache_harvest CACHE LIST_TXT OUT_TGZ: the modules CACHE holds beyond its shipped.txt
  # (compiled on this machine) are listed in LIST_TXT and packed, module folders whole, into OUT_TGZ (none: no
  # OUT_TGZ), for tools/device_prep.sh to merge at home. Session 18's lease compiled 15 broadphase modules that
  # the CPU-built cache lacks: mujoco_warp's _nxn_broadphase is specialised on geom_aabb.shape[0], the world
  # count where objects differ across worlds, and every fresh machine compiled them again.
  # Both lists are sorted here, in one collation: shipped.txt was sorted at home, and comm on lists sorted under
  # two locales reported 65 modules as new in session 15 where 11 were.
  local now shipped
  now=$(mktemp) shipped=$(mktemp)
  (cd "$1" && find . -name "*.sm*.cubin" -o -name "*.sm*.ptx" | LC_ALL=C sort > "$now"
   LC_ALL=C sort shipped.txt > "$shipped" 2>/dev/null
   LC_ALL=C comm -13 "$shipped" "$now" > "$now.new"
   { echo "shipped $(wc -l < "$shipped"), now $(wc -l < "$now")"; cat "$now.new"; } > "$2"
   xargs -r -n1 dirname < "$now.new" | sort -u > "$now.dirs"
   rm -f "$3"; [ ! -s "$now.dirs" ] || tar -czf "$3" -T "$now.dirs")
  local rc=$?
  rm -f "$now" "$now.new" "$now.dirs" "$shipped"
  return $rc
}
out_within_limit() {  # out_within_limit DIR N: at most N files in DIR, the most a device call brings back
  # (session 21: 11 files in $OUT, and the 8 that came back were actors, not session.tar.gz). The extras
  # go in this order: teacher_*.tar first, then the largest other files, never session.tar.gz; each is named.
  local dir=$1 n=$2 f
  while [ "$(find "$dir" -maxdepth 1 -type f | wc -l)" -gt "$n" ]; do
    f=$(ls -S "$dir"/teacher_*.tar 2>/dev/null | tail -1)
    [ -n "$f" ] || f=$(ls -S "$dir" | grep -vx session.tar.gz | head -1 | sed "s|^|$dir/|")
    [ -n "$f" ] && [ "$f" != "$dir/" ] || break
    echo "out_within_limit: $dir holds more than $n files, the most a call brings back: dropped $(basename "$f")" >&2
    rm -f "$f"
  done
}
