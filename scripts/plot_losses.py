#!/usr/bin/env python3
"""Plots a training run's losses.csv (written by `cns-edit train`) as a PNG.

Usage: scripts/plot_losses.py RUN/losses.csv OUT.png

Rows repeated by a resumed run keep their last value. Needs matplotlib.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def smooth(values, k=25):
    out, acc = [], []
    for v in values:
        acc.append(v)
        if len(acc) > k:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    rows = {}
    with open(sys.argv[1], newline="") as f:
        for row in csv.DictReader(f):
            rows[int(row["step"])] = row
    steps = sorted(rows)
    eps = [float(rows[s]["loss_eps"]) for s in steps]
    detail = [float(rows[s]["loss_detail"]) for s in steps]
    hours = float(rows[steps[-1]]["elapsed_secs"]) / 3600 if steps else 0.0
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
    ax.plot(steps, eps, color="#4a7bd0", alpha=0.25, lw=0.8)
    ax.plot(steps, smooth(eps), color="#4a7bd0", lw=1.8, label="diffusion eps-MSE (weighted t)")
    ax.plot(steps, detail, color="#d07b4a", alpha=0.25, lw=0.8)
    ax.plot(steps, smooth(detail), color="#d07b4a", lw=1.8, label="detail decoder MSE (normalised)")
    ax.set_xlabel("step (batch 8)")
    ax.set_ylabel("loss")
    ax.set_ylim(bottom=0)
    ax.set_title(f"bench model training: {len(steps)} steps, {hours:.1f} h on 1 CPU thread")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(sys.argv[2])


if __name__ == "__main__":
    main()
