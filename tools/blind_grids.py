"""Blind counts by eye of sample grids (the TRAINING.md files, "Session 31").

    python3 tools/blind_grids.py cut DIR --seed S NAME=GRID.png [NAME=GRID.png ...]
    python3 tools/blind_grids.py tally DIR_A:ANSWERS_A.txt [DIR_B:ANSWERS_B.txt]

`cut` splits each 8x8 grid (`cns-edit eval-samples --grid`) into its four 4x4 quarters,
shuffles the quarters of all the grids together with the seed, saves them as
`DIR/tile_NN.png` and keeps which is which in `DIR/mapping.json`; a judge is shown the tiles
only, each judge a folder of their own (another seed). Move `mapping.json` out of the folder
while a judge can read it, and back before `tally`. A judge answers one line per tile,
`tile_NN: 0110 1000 0001 0000 = 4` (1: the cell reads as the category). `tally` maps each
judge's answers back through their folder's mapping and prints each grid's count per judge
and, for two judges, the cells both marked and the cells they agree on.
"""

import json
import os
import random
import re
import sys

from PIL import Image


def cut(out_dir, seed, grids):
    os.makedirs(out_dir, exist_ok=True)
    tiles = []
    for name, path in grids:
        im = Image.open(path)
        w, h = im.size
        for qy in range(2):
            for qx in range(2):
                box = (qx * w // 2, qy * h // 2, (qx + 1) * w // 2, (qy + 1) * h // 2)
                tiles.append((name, qy * 2 + qx, im.crop(box)))
    random.Random(seed).shuffle(tiles)
    mapping = {}
    for i, (name, quarter, tile) in enumerate(tiles):
        fname = f"tile_{i:02d}.png"
        tile.save(os.path.join(out_dir, fname))
        mapping[fname] = [name, quarter]
    with open(os.path.join(out_dir, "mapping.json"), "w") as f:
        json.dump(mapping, f, indent=1)
    print(f"{len(tiles)} tiles -> {out_dir}")


def read_answers(path):
    answers = {}
    with open(path) as f:
        for m in re.finditer(r"(tile_\d\d): ([01 ]+)=", f.read()):
            answers[m.group(1) + ".png"] = m.group(2).replace(" ", "")
    return answers


def per_grid(folder, answers_path):
    with open(os.path.join(folder, "mapping.json")) as f:
        mapping = json.load(f)
    answers = read_answers(answers_path)
    missing = sorted(set(mapping) - set(answers))
    if missing:
        raise SystemExit(f"{answers_path}: no answer for {', '.join(missing)}")
    grids = {}
    for tile, bits in answers.items():
        if len(bits) != 16:
            raise SystemExit(f"{answers_path}: {tile} has {len(bits)} cells, not 16")
        name, quarter = mapping[tile]
        grids.setdefault(name, [None] * 4)[quarter] = bits
    return {name: "".join(q) for name, q in grids.items()}


def tally(args):
    judges = []
    for arg in args:
        folder, _, answers = arg.rpartition(":")
        judges.append(per_grid(folder, answers))
    for name in judges[0]:
        cells = [j[name] for j in judges]
        line = f"{name:12s} " + "  ".join(f"{c.count('1'):2d}/64" for c in cells)
        if len(cells) == 2:
            a, b = cells
            both = sum(x == y == "1" for x, y in zip(a, b))
            agree = sum(x == y for x, y in zip(a, b))
            line += f"  both {both:2d}  agree {agree}/64"
        print(line)


def main():
    if len(sys.argv) >= 5 and sys.argv[1] == "cut" and sys.argv[3] == "--seed":
        grids = [g.split("=", 1) for g in sys.argv[5:]]
        cut(sys.argv[2], int(sys.argv[4]), grids)
    elif len(sys.argv) >= 3 and sys.argv[1] == "tally":
        tally(sys.argv[2:])
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main()
