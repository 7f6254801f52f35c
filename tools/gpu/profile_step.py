#!/usr/bin/env python3
"""Time one training step of the PyTorch twin (as train.py's loop: encoder + U-Net epsilon
loss + detail-decoder MSE, backward, global-norm clip, AdamW, EMA) and one edit step (the
U-Net's ``features`` at block J on x_t, an L1 loss, backward to x_t), on the CPU with
``--threads`` threads, and break each down by kind of op with ``torch.profiler``.

The Rust model benchmark (``cargo bench -p cns-edit-engine --bench model``) runs it in the
same process tree to print the twin's rows next to its own. Prints one JSON object:

    {"threads": 2, "batch": 8, "train_step_s": ..., "edit_step_s": ...,
     "train_kinds": {"conv3d forward": s, ...}, "edit_kinds": {...}}

where each kind's seconds are per step (self CPU time of its aten ops; the kinds are the
Rust profile's: conv3d forward / input grad / weight grad, group norm forward / backward,
resample, attention, and "other").

Usage: profile_step.py --model assets/models/bench [--threads 2] [--batch 8] [--steps 3]
"""

import argparse
import json
import os
import sys
import time

import torch
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import model as M  # noqa: E402


def kind_of(name):
    """The Rust profile's kind of an aten op (by name), or "other"."""
    n = name.lower()
    if "convolution_backward" in n or "conv3d_backward" in n or "slow_conv3d_backward" in n:
        return "conv3d grads (input + weight)"
    if "conv" in n:
        return "conv3d forward"
    if "native_group_norm_backward" in n:
        return "group norm backward"
    if "group_norm" in n:
        return "group norm forward"
    if "upsample" in n or "avg_pool" in n:
        return "resample (up/pool)"
    if "bmm" in n or "softmax" in n or n.startswith("aten::matmul"):
        return "attention (matmul, softmax)"
    return "other"


def profile(fn, steps):
    """Wall seconds per call of ``fn`` and self CPU seconds per call by kind."""
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        fn()
    wall = (time.perf_counter() - start) / steps
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            fn()
    kinds = {}
    for ev in prof.key_averages():
        if not ev.key.startswith("aten::"):
            continue
        k = kind_of(ev.key)
        kinds[k] = kinds.get(k, 0.0) + ev.self_cpu_time_total / 1e6 / steps
    return wall, kinds


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="model folder (config.json + weights)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = M.load_model(args.model)
    cfg = model.config
    unet, encoder, detail = model.unet, model.encoder, model.detail
    c = cfg["unet"]["in_channels"]
    n = cfg["representation"]["resolution"] // (2 ** cfg["representation"]["levels"])
    b = args.batch
    x0 = torch.randn(b, c, n, n, n)
    d_in = torch.randn(b, 1, 2 * n, 2 * n, 2 * n)
    d_tg = torch.randn(b, 7, 2 * n, 2 * n, 2 * n)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-5, weight_decay=0.0)
    shadow = [p.detach().clone() for p in params]

    def train_step():
        t = torch.randint(0, 1000, (b,))
        noise = torch.randn_like(x0)
        x_t = 0.7 * x0 + 0.7 * noise
        eps = unet(x_t, t.float(), encoder(x0))
        loss = (eps - noise).pow(2).flatten(1).mean(1).mean()
        loss = loss + F.mse_loss(detail(d_in), d_tg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad for p in params if p.grad is not None]
        gnorm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        torch._foreach_mul_(grads, torch.clamp(1.0 / gnorm.clamp_min(1e-30), max=1.0))
        opt.step()
        with torch.no_grad():
            torch._foreach_mul_(shadow, 0.999)
            torch._foreach_add_(shadow, [p.detach() for p in params], alpha=0.001)

    j = cfg["unet"]["feature_block"]
    x1 = torch.randn(1, c, n, n, n)
    t1 = torch.tensor([200.0])
    with torch.no_grad():
        z1 = encoder(x1)
    for p in params:
        p.requires_grad_(False)
    x_var = x1.clone().requires_grad_(True)

    def edit_step():
        h = unet.features(x_var, t1, z1, j)[0]
        loss = h.abs().mean()
        if x_var.grad is not None:
            x_var.grad = None
        loss.backward()

    for p in params:
        p.requires_grad_(True)
    train_s, train_kinds = profile(train_step, args.steps)
    for p in params:
        p.requires_grad_(False)
    edit_s, edit_kinds = profile(edit_step, max(args.steps, 5))
    print(json.dumps({
        "threads": args.threads,
        "batch": b,
        "torch": torch.__version__,
        "train_step_s": train_s,
        "edit_step_s": edit_s,
        "train_kinds": train_kinds,
        "edit_kinds": edit_kinds,
    }))


if __name__ == "__main__":
    main()
