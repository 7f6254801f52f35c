# Helpers for driving the real editor window under Xvfb with xdotool, shared by
# scripts/xvfb_journeys.sh and scripts/xvfb_tools.sh (source it; it starts nothing itself).
#
# Needs: Xvfb, xdotool, ImageMagick `import`. The caller sets OUT (screenshot folder) and
# calls start_xvfb once, then start_editor BINARY [ARGS...] for each run of the editor (its log
# is $HOME_DIR/editor.log, its HOME a fresh folder, so no settings, recent files or recovery
# file of an earlier run carry over).

DISPLAY_NUM=${DISPLAY_NUM:-:97}
export DISPLAY=$DISPLAY_NUM
HOME_DIR=$(mktemp -d)

cleanup() {
  kill "${APP:-}" 2>/dev/null || true
  kill "${XVFB:-}" 2>/dev/null || true
  rm -rf "$HOME_DIR"
}
trap cleanup EXIT

# start_xvfb: a 1280x800 screen at $DISPLAY.
start_xvfb() {
  Xvfb "$DISPLAY_NUM" -screen 0 1280x800x24 >/dev/null 2>&1 &
  XVFB=$!
  sleep 1
}

# start_editor BINARY [ARGS...]: starts the editor (in $HOME_DIR, with a fresh HOME) and waits
# until it is ready to edit; a running one is closed first.
start_editor() {
  local bin=$1
  shift
  if [ -n "${APP:-}" ]; then
    kill "$APP" 2>/dev/null || true
    wait "$APP" 2>/dev/null || true
  fi
  RUNS=$((${RUNS:-0} + 1))
  local home="$HOME_DIR/home$RUNS"
  mkdir -p "$home"
  : >"$HOME_DIR/editor.log"
  (cd "$HOME_DIR" && HOME="$home" RUST_LOG=info exec "$bin" "$@" >"$HOME_DIR/editor.log" 2>&1) &
  APP=$!
  wait_log "Ready to edit" 120
  sleep 1
  # Without a window manager nothing gives the window keyboard focus: shortcuts need it.
  xdotool search --name "cns-edit" | head -1 | xargs -r xdotool windowfocus --sync
}

shot() { import -window root "$OUT/$1.png"; echo "screenshot $OUT/$1.png"; }
click() { xdotool mousemove "$1" "$2" click 1; sleep 0.5; }
# stroke X0 Y0 X1 Y1: press at (X0, Y0), move in 20 steps to (X1, Y1), release.
stroke() {
  xdotool mousemove "$1" "$2" mousedown 1
  for i in $(seq 1 20); do
    xdotool mousemove $(($1 + ($3 - $1) * i / 20)) $(($2 + ($4 - $2) * i / 20))
    sleep 0.05
  done
  xdotool mouseup 1
  sleep 0.5
}
# wait_log PATTERN SECONDS: waits until the editor's log shows PATTERN.
wait_log() {
  for _ in $(seq 1 "$2"); do
    if grep -q "$1" "$HOME_DIR/editor.log"; then return 0; fi
    sleep 1
  done
  echo "timed out waiting for: $1" >&2
  return 1
}
