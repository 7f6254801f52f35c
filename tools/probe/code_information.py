"""How much of a shape its code carries: ridge regression from the code z to the normalised
coarse volume x0 (fitted on the training split, judged on the validation split), beside the
mean shape, the nearest training code's shape, and PCA of x0 itself with as many components.

Input: the folder `cargo run --release -p cns-edit --example code_dump -- MODEL DIR` wrote.
Usage: python3 tools/probe/code_information.py DIR
"""
import json
import sys

import numpy as np


def load(folder, split, z_dim):
    z = np.fromfile(f"{folder}/{split}_z.f32", dtype=np.float32).reshape(-1, z_dim)
    x = np.fromfile(f"{folder}/{split}_x0.f32", dtype=np.float32).reshape(len(z), -1)
    return z, x


def main():
    folder = sys.argv[1]
    meta = json.load(open(f"{folder}/meta.json"))
    z, x = load(folder, "train", meta["z_dim"])
    zv, xv = load(folder, "valid", meta["z_dim"])
    channels = meta["channels"]
    assert (len(z), len(zv)) == (meta["train"], meta["valid"]), meta
    assert x.shape[1] == channels * meta["size"] ** 3, meta
    report(z, x, zv, xv, "all channels")
    # The first channel is the approximation band: the gross shape, without the finer bands.
    n0 = x.shape[1] // channels
    report(z, x[:, :n0], zv, xv[:, :n0], "the approximation channel")


def report(z, x, zv, xv, what):
    mse = lambda a, b: float(((a - b) ** 2).mean())
    mu_x = x.mean(0)
    mu_z, sd_z = z.mean(0), z.std(0) + 1e-6
    a, av = (z - mu_z) / sd_z, (zv - mu_z) / sd_z
    print(f"{len(z)} training / {len(zv)} validation codes; validation MSE of x0 ({what}, normalised):")
    print(f"  the training mean shape             {mse(xv, mu_x):.4f}")
    for lam in [0.1, 1.0, 10.0, 100.0]:
        w = np.linalg.solve(a.T @ a + lam * np.eye(a.shape[1]), a.T @ (x - mu_x))
        print(f"  ridge from z, lambda {lam:<6}        {mse(xv, av @ w + mu_x):.4f}")
    nearest = ((av[:, None, :] - a[None, :, :]) ** 2).sum(-1).argmin(1)
    print(f"  the nearest training code's shape   {mse(xv, x[nearest]):.4f}")
    _, _, vt = np.linalg.svd(x - mu_x, full_matrices=False)
    for k in [16, 64, z.shape[1]]:
        p = vt[:k]
        print(f"  PCA of x0, {len(p):>3} components          {mse(xv, (xv - mu_x) @ p.T @ p + mu_x):.4f}")


if __name__ == "__main__":
    main()
