#!/usr/bin/env bash
# Drives the real editor window under Xvfb with xdotool through the three journeys of the
# README (paint a region and delete it; drag a handle; save the result as GLB) and takes a
# screenshot at each stage, as a person at the keyboard would see it.
#
# Usage: scripts/xvfb_journeys.sh [BINARY] [OUT_DIR]
#   BINARY   default: target/release/cns-edit (build it with `cargo build --release`)
#   OUT_DIR  default: docs/journeys
# Needs: Xvfb, xdotool, ImageMagick `import` (scripts/xvfb_lib.sh), zenity (the file dialog rfd falls back to when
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
source scripts/xvfb_lib.sh
start_xvfb
start_editor "$(realpath "$BIN")"
shot 0-opened

# Journey (a): paint the right half of the seat with the brush, Delete, Apply.
click 87 61                       # Brush
for y in 345 360 375 390; do stroke 700 "$y" 900 $((y - 50)); done
shot a1-painted
click 35 259                      # Delete
click 68 318                      # Apply
sleep 5
shot a2-previewing
wait_log "Delete done in" 900
sleep 2
shot a3-deleted

# Journey (b): the drag tool on the top of the backrest, pulled up, Apply.
click 115 84                      # Drag
stroke 450 282 450 207            # (Symmetric is on: the mirrored handle follows)
shot b1-drag-set
click 68 300                      # Apply (the drag tool has its own panel)
sleep 5
shot b2-previewing
wait_log "Drag done in" 900
sleep 2
shot b3-dragged

# Journey (c): File > Save As..., type a path into the dialog, Enter; validate the GLB.
click 20 12                       # File
click 45 84                       # Save As... (below Open and Open Recent)
sleep 3
shot c1-save-dialog
# The dialog is a window of its own: give it the keyboard (no window manager does).
xdotool search --onlyvisible --name "zenity" | tail -1 | xargs -r xdotool windowfocus --sync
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
