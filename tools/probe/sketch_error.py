"""How well a model's sketch (engine/src/model/sketch.rs) estimates the normalised coarse
volume x0 from the code z: its mean squared error on the training and validation splits, all
channels and the approximation channel alone, beside the training mean shape (compare with
`code_information.py`'s ridge map on the same dump).

Input: the folder `cargo run --release -p cns-edit --example code_dump -- MODEL DIR` wrote,
with MODEL's encoder (or one whose codes the sketch was trained on).
Usage: python3 tools/probe/sketch_error.py MODEL DIR
"""
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "gpu"))
import model as M  # noqa: E402


def main():
    model_dir, folder = sys.argv[1], sys.argv[2]
    meta = json.load(open(f"{folder}/meta.json"))
    net = M.load_model(model_dir).eval()
    if net.sketch is None:
        raise SystemExit(f"{model_dir} has no sketch")
    c, s = meta["channels"], meta["size"]
    train_mean = None
    for split in ["train", "valid"]:
        z = np.fromfile(f"{folder}/{split}_z.f32", dtype=np.float32).reshape(-1, meta["z_dim"])
        x = np.fromfile(f"{folder}/{split}_x0.f32", dtype=np.float32).reshape(len(z), c, s, s, s)
        if train_mean is None:
            train_mean = x.mean(0)
        with torch.no_grad():
            est = torch.cat([net.sketch(torch.from_numpy(z[i:i + 64]))
                             for i in range(0, len(z), 64)]).numpy()
        err, base = (est - x) ** 2, (train_mean[None] - x) ** 2
        print(f"{split:>5} ({len(z)} shapes): sketch MSE {err.mean():.4f} (channel 0 "
              f"{err[:, 0].mean():.4f}); the training mean shape {base.mean():.4f} "
              f"({base[:, 0].mean():.4f})")


if __name__ == "__main__":
    main()
