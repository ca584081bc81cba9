#!/bin/bash
# Capture rig tui's screens in a tmux window (docs/tui_screens/README.md lists the steps).
# usage: docs/tui_screens/capture.sh WIDTH HEIGHT OUTDIR   (TUIARGS="--mode lockstep ..." adds
# options of rig tui); it works in a scratch directory under /tmp and stops its tmux session.
set -u
W=$1; H=$2; OUT=$(realpath -m "$3"); S=tui${W}x${H}
REPO=$(cd "$(dirname "$0")/../.." && pwd)
WORK=$(mktemp -d /tmp/rig-tui-capture.XXXXXX); mkdir -p "$OUT"
tmux kill-session -t $S 2>/dev/null
tmux new-session -d -s $S -x $W -y $H "cd $WORK && $REPO/.venv/bin/rig tui --runs-dir runs --cal-out cal.toml --quick ${TUIARGS:-}; sleep 30"
n=0
cap() { n=$((n+1)); f=$(printf "%s/%sx%s_%02d_%s.txt" $OUT $W $H $n "$1"); tmux capture-pane -p -t $S > "$f"; echo "captured $f"; }
waitfor() { # pattern timeout
  for i in $(seq 1 $(( $2 * 5 ))); do tmux capture-pane -p -t $S | grep -q -- "$1" && return 0; sleep 0.2; done
  echo "TIMEOUT waiting for '$1'"; return 1; }
key() { tmux send-keys -t $S "$@"; }
waitfor "E-STOP" 30; sleep 1; cap start
key c; waitfor "alive" 40; sleep 2; cap connect
key 2; sleep 1.5; key Enter; waitfor "a: accept" 120; sleep 1; cap calibrate_review
key a; sleep 1.5; key s; sleep 1.5; cap calibrate_saved
key 3; sleep 1.5; key g; waitfor "RUNNING" 60; waitfor "^t [0-9]" 90; sleep 6; cap run
key Tab; sleep 0.5; key End; key e; sleep 1; cap run_field_focused_e_typed
key C-e; waitfor "E-STOPPED" 30; sleep 2; cap run_estopped_field_focused
key Escape; sleep 0.5; key 1; waitfor "alive" 60; sleep 2; cap connect_after_estop
key 4; waitfor "Refresh" 20; sleep 2; cap past_runs
key ?; sleep 1; cap help
key ?; sleep 0.5; key q; sleep 3
tmux kill-session -t $S 2>/dev/null
rm -rf "$WORK"
echo done
