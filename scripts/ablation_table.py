#!/usr/bin/env python3
"""Markdown table of `cns-edit eval` ablation runs: per run (a folder holding results.csv),
our method's mean matching metric per operator, mean keep IoU (against its own unedited
decode) and mean seconds per edit, over the cases every run has.

usage: scripts/ablation_table.py NAME=DIR [NAME=DIR ...]
"""
import csv
import sys

METRIC = {
    "delete": ("delete_left", "delete: left"),
    "copy": ("copy_iou", "copy IoU"),
    "resize": ("resize_error", "resize: ratio error"),
    "drag": ("drag_distance", "drag: distance"),
    "rotate": ("rotate_error", "rotate: deg error"),
    "cut_paste": ("copy_iou", "cut-paste IoU"),
}


def load(path):
    with open(f"{path}/results.csv") as f:
        return {r["key"]: r for r in csv.DictReader(f) if r["method"] == "ours"}


def mean(values):
    values = [float(v) for v in values if v not in ("", "nan", "NaN")]
    return sum(values) / len(values) if values else float("nan")


def main():
    runs = [arg.rsplit("=", 1) for arg in sys.argv[1:]]
    data = [(name, load(path)) for name, path in runs]
    common = set.intersection(*(set(d) for _, d in data))
    ops = [op for op in METRIC if any(d[k]["operator"] == op for k in common for _, d in data[:1])]
    head = ["run"] + [METRIC[op][1] for op in ops] + ["keep IoU (vs own recon)", "s/edit"]
    print(f"{len(common)} cases in every run.\n")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for name, d in data:
        rows = [d[k] for k in sorted(common)]
        cells = [name]
        for op in ops:
            col = METRIC[op][0]
            cells.append(f"{mean(r[col] for r in rows if r['operator'] == op):.3f}")
        cells.append(f"{mean(r['keep_iou_recon'] for r in rows):.3f}")
        cells.append(f"{mean(r['secs'] for r in rows):.1f}")
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
