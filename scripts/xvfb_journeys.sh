#!/usr/bin/env bash
# Drives the real editor window under Xvfb with xdotool through the three journeys of the
# README (paint a region and delete it; drag a handle; save the result as GLB) and takes a
# screenshot at each stage, as a person at the keyboard would see it.
#
# Usage: scripts/xvfb_journeys.sh [BINARY] [OUT_DIR]
#   BINARY   default: target/release/cns-edit (build it with `cargo build --release`)
#   OUT_DIR  default: docs/journeys
# Needs: Xvfb, xdotool, ImageMagick `import`, zenity (the file dialog rfd falls back to when
# there is no desktop portal), node + `npm ci` for the glTF validator.
#
# The clicks are window coordinates of the default 1280x800 layout (tool panel on the left,
# viewport in the middle, default camera on the default bench); a changed layout needs new
# coordinates. Each step waits on what the window shows (the progress bar's text is not
# readable from outside), so the waits are generous: an edit on 2 CPU cores takes ~10-60 s.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${1:-target/release/cns-edit}
OUT=${2:-docs/journeys}
mkdir -p "$OUT"
DISPLAY_NUM=:97
export DISPLAY=$DISPLAY_NUM

Xvfb $DISPLAY_NUM -screen 0 1280x800x24 >/dev/null 2>&1 &
XVFB=$!
HOME_DIR=$(mktemp -d)
cleanup() {
  kill "${APP:-}" 2>/dev/null || true
  kill "$XVFB" 2>/dev/null || true
  rm -rf "$HOME_DIR"
}
trap cleanup EXIT
sleep 1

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

(cd "$HOME_DIR" && HOME="$HOME_DIR" RUST_LOG=info exec "$OLDPWD/$BIN" >"$HOME_DIR/editor.log" 2>&1) &
APP=$!
wait_log "Ready to edit" 120
sleep 1
shot 0-opened

# Journey (a): paint the right half of the seat with the brush, Delete, Apply.
click 87 61                       # Brush
for y in 345 360 375 390; do stroke 700 "$y" 900 $((y - 50)); done
shot a1-painted
click 35 236                      # Delete
click 68 295                      # Apply
sleep 5
shot a2-previewing
wait_log "Delete done in" 900
sleep 2
shot a3-deleted

# Journey (b): the drag tool on the top of the backrest, pulled up, Apply.
click 228 61                      # Drag
stroke 600 250 600 175
shot b1-drag-set
click 68 277                      # Apply (the drag tool has its own panel)
sleep 5
shot b2-previewing
wait_log "Drag done in" 900
sleep 2
shot b3-dragged

# Journey (c): File > Save As..., type a path into the dialog, Enter; validate the GLB.
click 20 12                       # File
click 45 62                       # Save As...
sleep 3
shot c1-save-dialog
xdotool key ctrl+a
xdotool type --delay 20 "$HOME_DIR/edited.glb"
xdotool key Return
sleep 3
shot c2-saved
if [ -f "$HOME_DIR/edited.glb" ]; then
  node tools/validate_gltf.mjs "$HOME_DIR/edited.glb" | tee "$OUT/c-validator.txt"
else
  echo "no file was saved" >&2
fi
grep -v "^\s*$" "$HOME_DIR/editor.log" | sed 's/\x1b\[[0-9;]*m//g' > "$OUT/editor.log"
