#!/usr/bin/env python3
"""Parity check of the PyTorch port against the Rust engine.

``python3 tools/gpu/parity.py MODEL_DIR DUMP_DIR [--device cuda]``
``python3 tools/gpu/parity.py MODEL_DIR --vs-cpu --device cuda`` (on the GPU machine, which
has no Rust: the device's f32 results against PyTorch's CPU ones, which this check ties to
Rust here; bf16 autocast differences are printed for information)

DUMP_DIR holds ``forward.safetensors`` written by
``cargo run -p cns-edit-engine --example dump_forward -- MODEL_DIR DUMP_DIR``: the inputs
(x, t, detail_in) and the Rust outputs (z, eps, features, detail_out). This script loads the
same weights into :mod:`model` (strict state-dict load), recomputes every output in f32 and
asserts, per output, ``max|torch - rust| <= tol * max(1, max|rust|)`` (default tol 1e-4).
It also runs the U-Net on the Rust z, so an encoder error cannot hide a U-Net error, and
checks that ``features`` + ``finish`` equals ``forward``. Exits non-zero on a failure.
"""

import argparse
import json
import os
import sys

import torch
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import model as M  # noqa: E402


def compare(name, got, want, tol):
    """(ok, record) for one output."""
    got = got.detach().double().cpu()
    want = want.double()
    if got.shape != want.shape:
        return False, {"name": name, "error": f"shape {tuple(got.shape)} vs {tuple(want.shape)}"}
    diff = (got - want).abs().max().item()
    scale = max(1.0, want.abs().max().item())
    rel = diff / scale
    return rel <= tol, {"name": name, "max_abs_diff": diff, "max_abs_rust": want.abs().max().item(),
                        "rel": rel}


def reference_on_cpu(model_dir, cfg):
    """Inputs like dump_forward's (seeded, not the same values) and PyTorch CPU outputs."""
    net = M.load_model(model_dir, "cpu").eval()
    g = torch.Generator().manual_seed(0)
    n = cfg["representation"]["resolution"] >> cfg["representation"]["levels"]
    c = cfg["unet"]["in_channels"]
    x = (torch.rand((2, c, n, n, n), generator=g) * 2 - 1) * 1.5
    t = torch.tensor([200.0, 731.0])
    dc = cfg["detail"]["in_channels"]
    din = torch.rand((1, dc, 2 * n, 2 * n, 2 * n), generator=g) * 2 - 1
    j = cfg["unet"]["feature_block"]
    with torch.no_grad():
        z = net.encoder(x)
        return {"x": x, "t": t, "z": z, "eps": net.unet(x, t, z),
                "features": net.unet.features(x, t, z, j)[0], "detail_in": din,
                "detail_out": net.detail(din),
                **({"sketch": net.sketch(z)} if net.sketch is not None else {})}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model_dir")
    ap.add_argument("dump_dir", nargs="?", help="dump_forward's output folder")
    ap.add_argument("--vs-cpu", action="store_true",
                    help="compare --device against PyTorch on the CPU (no dump needed)")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.device.startswith("cuda"):
        # Full f32 matmuls/convs on the GPU (TF32 would cost ~1e-3 relative).
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False

    net = M.load_model(args.model_dir, args.device).eval()
    if args.vs_cpu:
        d = reference_on_cpu(args.model_dir, net.config)
    elif args.dump_dir:
        d = load_file(os.path.join(args.dump_dir, "forward.safetensors"))
    else:
        ap.error("give DUMP_DIR or --vs-cpu")
    dev = args.device
    x, t = d["x"].to(dev), d["t"].to(dev)
    j = net.config["unet"]["feature_block"]
    results = []
    with torch.no_grad():
        z = net.encoder(x)
        results.append(compare("encoder z", z, d["z"], args.tol))
        z_rust = d["z"].to(dev)
        eps = net.unet(x, t, z_rust)
        results.append(compare("unet eps (rust z)", eps, d["eps"], args.tol))
        results.append(compare("unet eps (torch z)", net.unet(x, t, z), d["eps"], args.tol))
        h, emb, hs = net.unet.features(x, t, z_rust, j)
        results.append(compare(f"unet features (block {j})", h, d["features"], args.tol))
        eps2 = net.unet.finish(h, emb, z_rust, hs, j)
        results.append(compare("features+finish vs forward", eps2, eps.cpu(), 1e-6))
        results.append(compare("detail out", net.detail(d["detail_in"].to(dev)),
                               d["detail_out"], args.tol))
        if net.sketch is not None:
            if "sketch" not in d:
                raise SystemExit("the model has a sketch but the dump has no `sketch` output: "
                                 "dump it again with this build's dump_forward")
            results.append(compare("sketch (rust z)", net.sketch(z_rust), d["sketch"],
                                   args.tol))
        if args.vs_cpu and dev.startswith("cuda"):
            with torch.autocast("cuda", dtype=torch.bfloat16):
                zb = net.encoder(x)
                eb = net.unet(x, t, z_rust)
            for name, got, want in (("bf16 autocast z", zb, d["z"]),
                                    ("bf16 autocast eps", eb, d["eps"])):
                _, rec = compare(name, got.float(), want, 1.0)
                print(f"info {name}: max|diff| {rec['max_abs_diff']:.3e} "
                      f"(relative {rec['rel']:.3e})")
    ok = all(r[0] for r in results)
    for good, rec in results:
        mark = "ok  " if good else "FAIL"
        if "error" in rec:
            print(f"{mark} {rec['name']}: {rec['error']}")
        else:
            print(f"{mark} {rec['name']}: max|diff| {rec['max_abs_diff']:.3e} "
                  f"(max|rust| {rec['max_abs_rust']:.3f}, relative {rec['rel']:.3e})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"ok": ok, "tol": args.tol, "device": dev,
                       "results": [r for _, r in results]}, f, indent=2)
    print("PARITY OK" if ok else "PARITY FAILED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
