#!/usr/bin/env bash
# Drives the real editor window under Xvfb with xdotool through the tools of issue 18 and takes
# a screenshot at each stage: (d) Select part on a leg with Symmetric mode on, Select similar
# parts, then a delete of the leg and its mirror; (e) the command palette; (f) a shape the bench
# model does not know (a torus), with the honest-limits warning and Use Geometry only.
#
# Usage: scripts/xvfb_tools.sh [BINARY] [OUT_DIR]
#   BINARY   default: target/release/cns-edit (build it with `cargo build --release`)
#   OUT_DIR  default: docs/journeys
# Needs what scripts/xvfb_lib.sh needs (Xvfb, xdotool, ImageMagick `import`) and python3 (it
# writes the torus OBJ).
#
# The clicks are window coordinates of the default 1280x800 layout with the default camera on
# the default bench; a changed layout needs new coordinates.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=$(realpath "${1:-target/release/cns-edit}")
OUT=${2:-docs/journeys}
mkdir -p "$OUT"
source scripts/xvfb_lib.sh
start_xvfb

# Journey (e) first, on a fresh window: Ctrl+Shift+P, type part of a command's name.
start_editor "$BIN"
xdotool key ctrl+shift+p
sleep 1
xdotool type --delay 50 "sel"
sleep 1
shot e1-palette
xdotool key Escape
sleep 0.5

# Journey (d): Select part, hover the left end's back leg (its outline and its mirror's), click.
click 46 84                       # Select part
xdotool mousemove 420 540
sleep 1.5
shot d1-part-hover
click 420 540
sleep 1
shot d2-part-selected
click 70 139                      # Select similar parts
sleep 1
shot d3-similar-parts
click 420 540                     # a plain click: the leg (and its mirror) again
sleep 1
click 35 259                      # Delete
click 68 318                      # Apply
sleep 3
shot d4-previewing
wait_log "Delete done in" 900
sleep 2
shot d5-legs-deleted
grep -v "^\s*$" "$HOME_DIR/editor.log" | sed 's/\x1b\[[0-9;]*m//g' > "$OUT/tools-editor.log"

# Journey (f): a torus, which the bench model has not seen.
python3 - "$HOME_DIR/torus.obj" <<'PY'
import math, sys
R, r, nu, nv = 0.6, 0.25, 48, 24
with open(sys.argv[1], "w") as f:
    for i in range(nu):
        for j in range(nv):
            u, v = 2 * math.pi * i / nu, 2 * math.pi * j / nv
            f.write(f"v {(R + r * math.cos(v)) * math.cos(u)} {r * math.sin(v)} {(R + r * math.cos(v)) * math.sin(u)}\n")
    for i in range(nu):
        for j in range(nv):
            a, b = i * nv + j + 1, ((i + 1) % nu) * nv + j + 1
            c, d = ((i + 1) % nu) * nv + (j + 1) % nv + 1, i * nv + (j + 1) % nv + 1
            f.write(f"f {a} {d} {c}\nf {a} {c} {b}\n")
PY
start_editor "$BIN" "$HOME_DIR/torus.obj"
sleep 2
shot f1-unfamiliar-shape
grep -v "^\s*$" "$HOME_DIR/editor.log" | sed 's/\x1b\[[0-9;]*m//g' >> "$OUT/tools-editor.log"
