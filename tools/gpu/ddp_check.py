#!/usr/bin/env python3
"""Checks train.py's data-parallel path: N processes (torchrun, gloo on the CPU) with
``--batch B`` take the same steps as one process with ``--batch N*B``.

Both runs start from the same model folder (default: the shipped bench model) and train the
encoder, U-Net and detail decoder for a few steps on a synthetic pack (random normalised
coarse volumes and detail data, written to a temporary folder: no research data needed).
Their exported live weights must agree to float round-off: the gradients are the same means
over the same shapes, only summed in another order. Prints, per run, the loss rows and, per
network, the largest difference between the two runs beside the largest change the steps
made, and the norm of the difference of the two runs' updates over the norm of the update;
exits 1 when that ratio exceeds ``--tol`` for a network. (Adam's first steps move every
weight by about the learning rate whatever its gradient's size, so a weight whose gradient is
round-off can differ by a good part of its change: the norm is the measure, not the maximum.)

Usage: ``python3 tools/gpu/ddp_check.py [--init assets/models/bench] [--processes 2]
[--batch 2] [--steps 3]`` (CPU only; about a minute on 2 cores).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))


def write_synthetic_pack(path, cfg, shapes, seed):
    """A pack as pack_data.py writes it (coarse planes, shape, meta with the model's
    coarse_norm) plus detail_input / detail_target, all random."""
    rng = np.random.default_rng(seed)
    s = 16
    coarse = rng.standard_normal((shapes, 8, s, s, s)).astype("<f2")
    planes = np.ascontiguousarray(coarse.view(np.uint8).reshape(-1, 2).T)
    d_in = rng.standard_normal((shapes, 1, 2 * s, 2 * s, 2 * s)).astype(np.float16)
    d_tg = rng.standard_normal((shapes, 7, 2 * s, 2 * s, 2 * s)).astype(np.float16)
    meta = {"synthetic": True, "coarse_norm": cfg.get("coarse_norm")}
    np.savez(path, coarse_f16_planes=planes, coarse_shape=np.array(coarse.shape, np.int64),
             meta=json.dumps(meta), detail_input=d_in, detail_target=d_tg)


def run(cmd, log):
    print("$", " ".join(cmd), flush=True)
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT)
    if r.returncode != 0:
        sys.stdout.write(open(log).read())
        raise SystemExit(f"failed (rc {r.returncode}): {' '.join(cmd)}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--init", default=os.path.join(ROOT, "assets", "models", "bench"))
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--batch", type=int, default=2, help="per process")
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--tol", type=float, default=1e-3,
                    help="largest allowed |update difference| / |update| of a network")
    ap.add_argument("--keep", help="write the runs here instead of a temporary folder")
    args = ap.parse_args()
    from safetensors.numpy import load_file

    with open(os.path.join(args.init, "config.json")) as f:
        cfg = json.load(f)
    work = args.keep or tempfile.mkdtemp(prefix="ddp_check_")
    os.makedirs(work, exist_ok=True)
    pack = os.path.join(work, "pack.npz")
    write_synthetic_pack(pack, cfg, shapes=4 * args.processes * args.batch, seed=7)
    n, b = args.processes, args.batch
    common = ["--pack", pack, "--init", args.init, "--device", "cpu", "--steps",
              str(args.steps), "--lr", str(args.lr), "--warmup", "0", "--export", "live",
              "--threads", "1", "--seed", "3"]
    train = os.path.join(HERE, "train.py")
    one = os.path.join(work, "one")
    many = os.path.join(work, "many")
    run([sys.executable, train, *common, "--out", one, "--batch", str(n * b),
         "--detail-batch", str(n * b)], os.path.join(work, "one.log"))
    run([sys.executable, "-m", "torch.distributed.run", "--standalone",
         f"--nproc_per_node={n}", train, *common, "--out", many, "--batch", str(b),
         "--detail-batch", str(b)], os.path.join(work, "many.log"))

    for name, out in (("1 process, batch %d" % (n * b), one),
                      ("%d processes, batch %d each" % (n, b), many)):
        print(f"\n{name}: losses.csv")
        print(open(os.path.join(out, "losses.csv")).read().rstrip())

    init = load_file(os.path.join(args.init, "model.safetensors"))
    w1 = load_file(os.path.join(one, "model", "model.safetensors"))
    w2 = load_file(os.path.join(many, "model", "model.safetensors"))
    if set(w1) != set(w2):
        raise SystemExit("the two exports hold different tensors")
    rows = {}
    for k in sorted(w1):
        kind = k.split(".")[0]
        a, c, w0 = w1[k].astype(np.float64), w2[k].astype(np.float64), init[k].astype(np.float64)
        r = rows.setdefault(kind, {"max_diff": 0.0, "max_change": 0.0, "diff2": 0.0,
                                   "change2": 0.0})
        r["max_diff"] = max(r["max_diff"], float(np.abs(a - c).max()))
        r["max_change"] = max(r["max_change"], float(np.abs(a - w0).max()))
        r["diff2"] += float(((a - c) ** 2).sum())
        r["change2"] += float(((a - w0) ** 2).sum())
    print("\n| networks | max abs difference (N processes vs 1) | max abs change (steps) "
          "| norm of update difference / norm of update |")
    print("| --- | --- | --- | --- |")
    worst = 0.0
    for kind, r in rows.items():
        ratio = (r["diff2"] / r["change2"]) ** 0.5 if r["change2"] > 0 else float("inf")
        worst = max(worst, ratio)
        print(f"| {kind} | {r['max_diff']:.3g} | {r['max_change']:.3g} | {ratio:.3g} |")
    print(f"\nlargest update difference ratio: {worst:.3g} (tol {args.tol})")
    if worst == float("inf"):
        raise SystemExit("FAIL: the steps left a network unchanged")
    if worst > args.tol:
        raise SystemExit("FAIL: the data-parallel run differs from the single process")
    print("OK: the data-parallel steps equal the single process's")


if __name__ == "__main__":
    main()
