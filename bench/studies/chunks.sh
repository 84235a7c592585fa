#!/bin/bash
# Run a study sweep in the background in chunks of at most 45 minutes until a deadline; after each
# chunk (the sweep checkpoints at its --wall-time) keep it (keep.py), refresh the docs' generated
# blocks (refresh_docs.py) and commit only those paths, so that a machine lost mid-session loses one
# chunk at most. How the h_pk scan has run since session 26 (docs/decisions/0024).
#
#   bench/studies/chunks.sh DEADLINE_EPOCH LABEL [RUNNING_PID START_EPOCH WALL_S]
#
# DEADLINE_EPOCH: no chunk starts with less than 15 minutes left, none runs past it (leave the
# session's CI its time after it); the chunks also end when the sweep is complete, refused or stopped. LABEL: what the provenance says of the session ("session 28,
# 2026-12-24"). With RUNNING_PID a chunk already running (started at START_EPOCH with
# --wall-time WALL_S) is waited for and kept first. Started detached, from the repository:
#   nohup setsid bench/studies/chunks.sh $(date -d '01:00 UTC' +%s) "session N, DATE" > chunks.out 2>&1 < /dev/null &
# Environment: STUDY (the sweep file's name, hpk_scan), OUT (the sweep directory, /work/studies/$STUDY),
# CODE (the git checkout whose code runs it: a worktree held at the study's commit; default this one),
# WORKERS (2).
# Stopped by a signal (kill PID, Ctrl-C, a closed terminal) it stops the running chunk's sweep as
# `kill` stops a sweep (its replicas checkpoint), keeps that chunk and ends: the sweep needs the
# package link this script removes when it ends.
set -u
DEADLINE=$1 LABEL=$2
REPO=$(cd "$(dirname "$0")/../.." && pwd)
STUDY=${STUDY:-hpk_scan} OUT=${OUT:-/work/studies/${STUDY:-hpk_scan}} CODE=${CODE:-$REPO} WORKERS=${WORKERS:-2}
PY=$REPO/.venv/bin
CMD="hopperlab sim sweep bench/studies/$STUDY.toml --out $OUT --workers $WORKERS"
# the sweep imports the package from CODE (the repository is the package: a flat layout)
PKG=$(mktemp -d) && ln -s "$CODE" "$PKG/hopperlab"
trap 'rm -r "$PKG"' EXIT
STOP=0 SWEEP=
on_signal() {
  echo "$(date -u +%H:%M) signalled: stopping the running chunk, then keeping it"
  STOP=1
  [ -n "$SWEEP" ] && kill -TERM "$SWEEP" 2>/dev/null
}
trap on_signal TERM INT HUP

keep_chunk() {  # HH:MM-start HH:MM-end wall_s start_epoch end_epoch
  (cd "$REPO" &&
   "$PY/python" bench/studies/keep.py "$OUT" "$STUDY" --code "$CODE" --wall-s $(($5 - $4)) --command \
     "$CMD --wall-time $3 (nice -n 19, code at $(git -C "$CODE" rev-parse --short HEAD); $LABEL: $1-$2, one of the session's chunks, each kept and committed)" &&
   { "$PY/python" bench/studies/refresh_docs.py || echo "refresh_docs failed"; } &&
   P="bench/studies/results docs/decisions/0024-hpk-scan-plan.md docs/cluster.md docs/decisions/0009-fast-preset-study.md docs/twin.md" &&
   for try in 1 2 3 4 5; do  # another commit may hold the index's lock for a moment
     git add -A $P && git commit -q --only $P -m "$STUDY kept after a chunk of $LABEL ($1-$2); docs' blocks refreshed" && break
     [ $try -lt 5 ] && sleep 3
   done && echo "$(date -u +%H:%M) kept") || echo "keep of $1-$2 failed"
}

if [ $# -ge 5 ]; then
  echo "waiting for the running chunk (pid $3)"
  while kill -0 "$3" 2>/dev/null; do sleep 10; done
  keep_chunk "$(date -u -d @"$4" +%H:%M)" "$(date -u +%H:%M)" "$5" "$4" "$(date +%s)"
fi
while [ $STOP = 0 ]; do
  left=$((DEADLINE - $(date +%s)))
  if [ $left -lt 900 ]; then echo "$(date -u +%H:%M) stop: ${left}s left"; break; fi
  wall=$((left < 2700 ? left : 2700))
  start=$(date +%s) hs=$(date -u +%H:%M)
  echo "$hs chunk, --wall-time $wall"
  (cd "$CODE" && PYTHONPATH=$PKG exec nice -n 19 $PY/$CMD --wall-time $wall) &  # exec: $! is the sweep's pid
  SWEEP=$!
  wait $SWEEP; rc=$?
  while kill -0 $SWEEP 2>/dev/null; do wait $SWEEP; rc=$?; done  # a handled signal ends a wait early
  SWEEP=
  echo "sweep exit $rc"
  keep_chunk "$hs" "$(date -u +%H:%M)" "$wall" "$start" "$(date +%s)"
  # 1: replicas left to run, stopped at --wall-time; 0: the sweep is complete; else refused or stopped
  if [ $rc -ne 1 ]; then echo "$(date -u +%H:%M) stop: the sweep exited $rc"; break; fi
done
