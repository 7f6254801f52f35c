#!/usr/bin/env python3
"""Puts a detail decoder trained alone into a model folder: the encoder and U-Net of one
model folder with the ``detail.*`` tensors of another.

Usage: ``tools/gpu/merge_detail.py MODEL DETAIL_MODEL OUT``

``MODEL`` is a model folder whose encoder and U-Net are kept (e.g. ``train.py``'s export of an
encoder + U-Net run), ``DETAIL_MODEL`` one whose detail decoder is taken (e.g. the export of a
``train.py --only-detail`` run started from the same initial model, run at the same time).
Both must have the same architecture, representation and normalisation, or nothing is
written. ``OUT`` gets ``model.safetensors`` (f32) and ``config.json`` whose ``training``
records both runs as ``phases``; ``cns-edit export-model --from-model OUT`` then stores it as
f16 and fits the code prior. An existing ``OUT`` is refused.
"""
import json
import os
import sys

import torch
from safetensors.torch import load_file, save_file

# Config entries that must agree between the two folders.
SAME = ["unet", "encoder", "detail", "representation", "schedule", "coarse_norm", "fine_norm",
        "category"]


def load(folder):
    with open(os.path.join(folder, "config.json")) as f:
        cfg = json.load(f)
    return cfg, load_file(os.path.join(folder, "model.safetensors"))


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    model_dir, detail_dir, out = sys.argv[1:]
    if os.path.exists(out):
        sys.exit(f"{out} exists: choose a new folder")
    cfg, tensors = load(model_dir)
    dcfg, dtensors = load(detail_dir)
    for key in SAME:
        if cfg.get(key) != dcfg.get(key):
            sys.exit(f"{model_dir} and {detail_dir} differ in {key!r}")
    detail = {k: v for k, v in dtensors.items() if k.startswith("detail.")}
    ours = {k for k in tensors if k.startswith("detail.")}
    if not detail or set(detail) != ours:
        sys.exit(f"the detail tensors of {detail_dir} do not match those of {model_dir}")
    for k, v in detail.items():
        if v.shape != tensors[k].shape:
            sys.exit(f"{k}: shape {tuple(v.shape)} in {detail_dir}, {tuple(tensors[k].shape)}")
        tensors[k] = v
    merged = {k: v.to(torch.float32).contiguous() for k, v in tensors.items()}

    def phase(c, what):
        t = c.get("training") or {}
        return {"what": what, "step": t.get("step"), "batch_size": t.get("batch_size"),
                "weights": t.get("weights"), "run": t.get("gpu_run")}

    training = dict(cfg.get("training") or {})
    training.pop("gpu_run", None)
    training["weights"] = (f"{(cfg.get('training') or {}).get('weights')} (encoder, U-Net), "
                           f"{(dcfg.get('training') or {}).get('weights')} (detail decoder)")
    training["phases"] = [
        phase(cfg, f"encoder + U-Net from {os.path.abspath(model_dir)}"),
        phase(dcfg, f"detail decoder from {os.path.abspath(detail_dir)}"),
    ]
    cfg["training"] = training
    os.makedirs(out)
    save_file(merged, os.path.join(out, ".model.safetensors.tmp"))
    os.replace(os.path.join(out, ".model.safetensors.tmp"), os.path.join(out, "model.safetensors"))
    with open(os.path.join(out, "config.json"), "w") as f:
        json.dump(cfg, f, indent=2)
    print(f"wrote {out}: {len(merged)} tensors, {len(detail)} from {detail_dir}")


if __name__ == "__main__":
    main()
