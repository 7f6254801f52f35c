#!/usr/bin/env python3
"""Plots training loss logs (`losses.csv` of `cns-edit train` or tools/gpu/train.py) as a PNG.

Usage: scripts/plot_losses.py OUT.png LOG.csv[=LABEL] [LOG.csv[=LABEL] ...]

The title names the category: set PLOT_TITLE to change it (default "bench model training on
CPU"); PLOT_LOSS names the diffusion loss in the legend (default "eps-MSE (weighted t)"; the
`loss_eps` column holds whichever target the run's model predicts).

Several logs are drawn one after the other on the same step axis (a run continued by
another trainer). Rows repeated by a resumed run keep their last value; detail losses of 0
(a phase that did not train the detail decoder) are left out. Needs matplotlib.
"""
import csv
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def smooth(values, k=50):
    out, acc = [], []
    for v in values:
        acc.append(v)
        if len(acc) > k:
            acc.pop(0)
        out.append(sum(acc) / len(acc))
    return out


def read(path):
    rows = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            rows[int(row["step"])] = row
    return [rows[s] for s in sorted(rows)]


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    loss_name = os.environ.get("PLOT_LOSS", "eps-MSE (weighted t)")
    fig, ax = plt.subplots(figsize=(8, 4), dpi=110)
    colors = ["#4a7bd0", "#2a9d6f", "#8e5bd0"]
    for i, arg in enumerate(sys.argv[2:]):
        path, _, label = arg.partition("=")
        rows = read(path)
        steps = [int(r["step"]) for r in rows]
        eps = [float(r["loss_eps"]) for r in rows]
        c = colors[i % len(colors)]
        name = label or path
        ax.plot(steps, eps, color=c, alpha=0.2, lw=0.6)
        ax.plot(steps, smooth(eps), color=c, lw=1.8, label=f"{loss_name}: {name}")
        detail = [(int(r["step"]), float(r["loss_detail"])) for r in rows if float(r["loss_detail"]) > 0]
        if detail:
            ax.plot(
                [s for s, _ in detail],
                smooth([d for _, d in detail]),
                color="#d07b4a",
                lw=1.4,
                label=f"detail decoder MSE: {name}",
            )
    ax.set_xlabel("step (batch 8)")
    ax.set_ylabel("loss (normalised units)")
    ax.set_ylim(0, 1.2)
    ax.set_title(os.environ.get("PLOT_TITLE", "bench model training on CPU"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(sys.argv[1])


if __name__ == "__main__":
    main()
