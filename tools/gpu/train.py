#!/usr/bin/env python3
"""Continue training the shape model on a GPU (the PyTorch twin of engine/src/train/mod.rs).

One step, as the Rust ``Trainer::step_on``:

* a batch of normalised coarse volumes x0 (drawn uniformly with replacement);
* ``z = encoder(x0)`` conditions the U-Net (DiffAE: encoder and U-Net trained jointly);
* timesteps from the ``Weighted`` sampler (``t <= small_t_max`` with probability
  ``small_t_prob``, uniform within each part), loss weights ``(1/T) / p(t)``
  (engine/src/diffusion/timestep_sampler.rs), linear betas (schedule.rs),
  ``x_t = sqrt(abar) x0 + sqrt(1 - abar) noise``;
* ``loss = mean_b(w_b * mean(eps_pred - noise)^2)``, or for a v-model (the config's
  ``schedule.prediction`` is ``"v"``) ``mean_b(w_b * mean(v_pred - v)^2)`` with
  ``v = sqrt(abar) noise - sqrt(1 - abar) x0`` (+ detail-decoder MSE when the pack has
  ``detail_input`` / ``detail_target``, or ``--detail-pack`` gives them; otherwise the detail
  decoder is frozen and exported as it was loaded);
* with ``--only-detail`` (the Rust ``TrainNetworks::Detail``): the detail-decoder MSE alone
  on a batch of ``--batch`` shapes of ``--detail-pack`` (a safetensors file from
  ``cargo run -p cns-edit-engine --example detail_pack``), the encoder and U-Net frozen and
  exported as loaded; ``--detail-valid`` (the same file for the validation split) logs the
  validation detail MSE of the live and EMA decoders to ``valid.csv``;
* global-norm clipping (scale ``clip / norm`` when the norm exceeds ``clip``), AdamW
  (decoupled decay, bias-corrected moments: the same update as optim.rs), learning rate
  ``lr * min(1, step / warmup_steps)`` on the run's global step times an extra linear ramp
  over this run's first ``--warmup`` steps (for a raised GPU learning rate);
* EMA ``shadow = d shadow + (1 - d) param`` with ``d = min(decay, (1 + k) / (10 + k))`` at
  update ``k = global step - 1`` (ema.rs).

Initialisation (``--init``): a model folder (``config.json`` + ``model.safetensors``: the
weights start both the live and the EMA copy; the step count is ``training.step`` of the
config) or a training checkpoint folder (``checkpoint.json`` + ``checkpoint.safetensors``:
``p.`` live weights, ``ema.`` averages, ``m.`` / ``v.`` Adam moments, the step), so the GPU
run continues the CPU run.

Outputs under ``--out``: ``model/config.json`` + ``model/model.safetensors`` (the EMA weights
by default, f32 by default, names and config exactly as engine/src/model/weights.rs writes
them, so ``ShapeModel::load`` reads the folder), ``losses.csv`` (the Rust trainer's
columns: step,loss_eps,loss_detail,grad_norm,lr,elapsed_secs) and ``summary.json``.

Data-parallel (``torchrun --nproc_per_node N tools/gpu/train.py ...``: gloo on the CPU, NCCL
on GPUs, one GPU per process): ``--batch`` (and ``--detail-batch``) are per process, so the
step sees ``N * batch`` shapes. Every process draws the whole step's shapes, timesteps and
noise from the same generator and takes its own slice, and the networks are wrapped in
``DistributedDataParallel`` (gradients averaged over the processes), so N processes take
exactly the step one process takes with ``N * batch`` (``ddp_check.py`` checks it). Process 0
alone logs, validates, checkpoints and exports; the processes agree each step on whether to
stop (budget, ``--steps``, signals).

``--minutes`` bounds the wall time: training stops when the next step would end past the
budget minus the time the export needs, then exports. SIGTERM / SIGINT stop it the same way
(after the current step: final validation, export, checkpoint).

``--checkpoint-minutes M`` (0: off) writes ``OUT/checkpoint/`` every M minutes and at the
end: ``checkpoint.safetensors`` (``p.`` live weights, ``ema.`` averages, ``m.`` / ``v.`` Adam
moments of the trained weights, f32) and ``checkpoint.json`` (step, Adam step, generator
state, settings, model config), swapped in as a whole folder (the previous one is
``OUT/checkpoint.old`` for a moment). Each checkpoint also re-exports ``OUT/model`` (and
``OUT/model_live`` with ``--export-live-too``), so the current weights can be evaluated at any
time. ``--resume`` continues the run in ``--out`` from that checkpoint exactly (weights, EMA,
Adam moments and step, generator, the ``--warmup`` ramp), appending to ``losses.csv`` and
``valid.csv`` (rows after the checkpoint's step are dropped); ``--init OUT/checkpoint`` with
another ``--out`` starts a new run from it.
"""

import argparse
import base64
import csv
import json
import os
import shutil
import signal
import sys
import time

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.nn.parallel import DistributedDataParallel

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import model as M  # noqa: E402
from pack_data import load_coarse  # noqa: E402


def linear_alphas_cumprod(sched):
    """``abar_t`` of the linear beta schedule (numpy linspace, both ends), in f64."""
    n = sched["num_train_timesteps"]
    betas = np.linspace(sched["beta_start"], sched["beta_end"], n, dtype=np.float64)
    return np.cumprod(1.0 - betas)


class TimestepSampler:
    """engine/src/diffusion/timestep_sampler.rs: uniform or ``weighted`` timesteps."""

    def __init__(self, spec, T):
        self.T = T
        self.kind = spec.get("kind", "uniform")
        if self.kind == "weighted":
            self.small = int(spec["small_t_max"])
            self.p = float(spec["small_t_prob"])
            if not (0.0 < self.p < 1.0) or self.small + 1 >= T:
                raise ValueError(f"bad timestep sampling {spec}")

    def sample(self, b, gen, device):
        """``b`` timesteps (int64) and their importance weights (f32), drawn on ``device``
        with generator ``gen`` (so a CUDA step never waits for a host copy)."""
        if self.kind != "weighted":
            t = torch.randint(0, self.T, (b,), generator=gen, device=device)
            return t, torch.ones(b, device=device)
        small = torch.rand(b, generator=gen, device=device) < self.p
        t_small = torch.randint(0, self.small + 1, (b,), generator=gen, device=device)
        t_large = torch.randint(self.small + 1, self.T, (b,), generator=gen, device=device)
        t = torch.where(small, t_small, t_large)
        p_small = self.p / (self.small + 1)
        p_large = (1 - self.p) / (self.T - self.small - 1)
        w_small, w_large = 1.0 / (self.T * p_small), 1.0 / (self.T * p_large)
        w = torch.where(small, torch.full((b,), w_small, device=device),
                        torch.full((b,), w_large, device=device))
        return t, w


def load_init(path):
    """(model config, live state, ema state, adam moments {name: (m, v)} or None, step,
    train config or None, checkpoint state dict or {}) from a model folder or a checkpoint
    folder."""
    ckpt_json = os.path.join(path, "checkpoint.json")
    if os.path.exists(ckpt_json):
        with open(ckpt_json) as f:
            state = json.load(f)
        tensors = M.load_safetensors_state(os.path.join(path, "checkpoint.safetensors"))
        pick = lambda p: {k[len(p):]: v for k, v in tensors.items() if k.startswith(p)}  # noqa: E731
        live, ema = pick("p."), pick("ema.")
        m, v = pick("m."), pick("v.")
        moments = {k: (m[k], v[k]) for k in live if k in m and k in v}
        return (state["model"], live, ema, moments, int(state["step"]), state.get("train"),
                state)
    cfg = M.load_config(path)
    live = M.load_safetensors_state(os.path.join(path, "model.safetensors"))
    training = cfg.get("training") or {}
    step = int(training.get("step", 0)) if isinstance(training, dict) else 0
    return cfg, live, {k: v.clone() for k, v in live.items()}, None, step, None, {}


CKPT_DIR = "checkpoint"


def find_checkpoint(out):
    """The checkpoint folder of the run in ``out`` (``checkpoint``, or ``checkpoint.old`` when a
    save was cut between its two renames), or None."""
    for name in (CKPT_DIR, CKPT_DIR + ".old"):
        d = os.path.join(out, name)
        if os.path.exists(os.path.join(d, "checkpoint.json")):
            return d
    return None


def write_json_atomic(path, obj):
    tmp = os.path.join(os.path.dirname(path), "." + os.path.basename(path) + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def drop_rows_after(path, step):
    """Keeps the header and the rows of a CSV log whose step is <= ``step`` (a resumed run
    trains the steps after its checkpoint again and logs them again)."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        lines = f.read().splitlines()
    kept = [ln for i, ln in enumerate(lines)
            if i == 0 or not ln.split(",")[0].isdigit() or int(ln.split(",")[0]) <= step]
    if len(kept) != len(lines):
        tmp = path + ".tmp"
        with open(tmp, "w") as f:
            f.write("\n".join(kept) + "\n")
        os.replace(tmp, path)


def open_log(path, header, append):
    """A csv writer on ``path`` (appending when ``append`` and it exists, else new with
    ``header``) and its file."""
    exists = append and os.path.exists(path) and os.path.getsize(path) > 0
    f = open(path, "a" if exists else "w", newline="")
    w = csv.writer(f)
    if not exists:
        w.writerow(header)
    return w, f


class StepNets(torch.nn.Module):
    """The networks one step runs, as one module, so that ``DistributedDataParallel`` sees
    the whole step's forward: the encoder and U-Net (unless ``x_t`` is None) and the detail
    decoder (unless ``d_in`` is None)."""

    def __init__(self, unet, encoder, detail):
        super().__init__()
        self.unet, self.encoder, self.detail = unet, encoder, detail

    def forward(self, x0, x_t, t, d_in, amp):
        eps = pred = None
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
            if x_t is not None:
                eps = self.unet(x_t, t, self.encoder(x0))
            if d_in is not None:
                pred = self.detail(d_in)
        return eps, pred


def init_distributed(device):
    """(rank, world size, device) of this process: under torchrun (``WORLD_SIZE`` > 1) the
    process group is set up (NCCL on CUDA, one GPU per local rank; gloo on the CPU)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, torch.device(device)
    dev = torch.device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(dev)
    dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size(), dev


def validation_loss(unet, encoder, x0, sqrt_ab, sqrt_1mab, amp, batch=64, seed=1234,
                    v_model=False):
    """Mean eps-MSE on ``x0`` at fixed timesteps (an even grid over 0..T, so it estimates the
    uniform-t objective) and fixed noise: comparable across steps and runs (a v-model's
    output is converted to eps first)."""
    n = x0.shape[0]
    T = sqrt_ab.shape[0]
    g = torch.Generator(device=x0.device).manual_seed(seed)
    t_all = (torch.arange(n, device=x0.device) * T // max(1, n)).clamp_max(T - 1)
    total = 0.0
    with torch.no_grad():
        for i in range(0, n, batch):
            x = x0[i:i + batch].float()
            t = t_all[i:i + batch]
            noise = torch.randn(x.shape, generator=g, device=x.device)
            xt = sqrt_ab[t].view(-1, 1, 1, 1, 1) * x + sqrt_1mab[t].view(-1, 1, 1, 1, 1) * noise
            with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
                eps = unet(xt, t.float(), encoder(x)).float()
            if v_model:
                eps = sqrt_ab[t].view(-1, 1, 1, 1, 1) * eps + sqrt_1mab[t].view(-1, 1, 1, 1, 1) * xt
            total += (eps - noise).pow(2).flatten(1).mean(1).sum().item()
    return total / n


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pack", help="bench_pack.npz from pack_data.py (not with --only-detail)")
    ap.add_argument("--detail-pack", help="detail_pack example output (detail_input/_target)")
    ap.add_argument("--detail-valid", help="the same for the validation split")
    ap.add_argument("--only-detail", action="store_true",
                    help="train the detail decoder alone (needs --detail-pack)")
    ap.add_argument("--init", help="model folder or checkpoint folder (not with --resume)")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run in --out from OUT/checkpoint")
    ap.add_argument("--checkpoint-minutes", type=float, default=0.0,
                    help="write OUT/checkpoint (and re-export OUT/model) every this many "
                         "minutes and at the end (0: no checkpoint)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--minutes", type=float, default=9.0, help="wall-clock budget")
    ap.add_argument("--steps", type=int, default=0, help="stop after this many steps (0: budget)")
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=None, help="default: the checkpoint's, else 2e-4")
    ap.add_argument("--warmup", type=int, default=100,
                    help="linear ramp over this run's first steps (0: none)")
    ap.add_argument("--ema-decay", type=float, default=None, help="default: checkpoint's or 0.999")
    ap.add_argument("--grad-clip", type=float, default=1.0)
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--small-t-max", type=int, default=250)
    ap.add_argument("--small-t-prob", type=float, default=0.5)
    ap.add_argument("--detail-batch", type=int, default=8)
    ap.add_argument("--amp", choices=["none", "bf16"], default="bf16",
                    help="bf16 autocast on CUDA (ignored on the CPU)")
    ap.add_argument("--compile", action="store_true", help="torch.compile the networks")
    ap.add_argument("--export", choices=["ema", "live"], default="ema")
    ap.add_argument("--dtype", choices=["f32", "f16"], default="f32")
    ap.add_argument("--export-live-too", action="store_true",
                    help="also write the live weights to OUT/model_live")
    ap.add_argument("--valid", help="validation pack (pack_data.py --split validation)")
    ap.add_argument("--valid-every", type=int, default=1000, help="steps between validations")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="CPU threads (torch)")
    ap.add_argument("--log-every", type=int, default=50)
    args = ap.parse_args()
    existing = find_checkpoint(args.out)
    if args.resume:
        if existing is None:
            raise SystemExit(f"--resume: no checkpoint in {args.out}")
        if args.init and os.path.abspath(args.init) != os.path.abspath(existing):
            raise SystemExit("--resume takes the checkpoint in --out: leave --init out")
        args.init = existing
    elif args.init is None:
        raise SystemExit("--init is required (unless --resume)")
    elif existing is not None and args.checkpoint_minutes > 0:
        raise SystemExit(f"{args.out} already holds a checkpointed run: pass --resume to "
                         "continue it, or choose another --out")

    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum
        print(f"signal {signum}: stopping after this step", flush=True)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    t_start = time.time()
    torch.set_num_threads(args.threads)
    rank, world, dev = init_distributed(args.device)
    main_process = rank == 0
    cuda = dev.type == "cuda"
    if cuda:
        torch.backends.cudnn.benchmark = True
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    torch.manual_seed(args.seed)
    dev_gen = torch.Generator(device=dev).manual_seed(args.seed)

    os.makedirs(args.out, exist_ok=True)
    cfg, live, ema_init, moments, step0, train_cfg, ckpt_state = load_init(args.init)
    train_cfg = train_cfg or {}
    # A checkpoint of this script records the run it continues (the first init, the steps and
    # seconds so far) and the Adam step count (the Rust trainer's is the global step).
    run_before = ckpt_state.get("run") or {}
    origin_init = run_before.get("init") or os.path.abspath(args.init)
    origin_step = int(run_before.get("init_step", step0))
    steps_before = int(run_before.get("steps", 0)) if args.resume else 0
    secs_before = float(run_before.get("secs", 0.0)) if args.resume else 0.0
    # the logs' elapsed_secs: wall time of the whole run (validation and checkpoints included)
    wall_before = float(run_before.get("wall_secs", secs_before)) if args.resume else 0.0
    if not args.resume:
        origin_init, origin_step = os.path.abspath(args.init), step0
    adam_step0 = int(ckpt_state.get("adam_step", step0))
    adam = train_cfg.get("adamw", {})
    lr = args.lr if args.lr is not None else adam.get("lr", 2e-4)
    beta1, beta2, eps_adam = adam.get("beta1", 0.9), adam.get("beta2", 0.999), adam.get("eps", 1e-8)
    ema_decay = args.ema_decay if args.ema_decay is not None else train_cfg.get("ema_decay", 0.999)
    warmup_global = train_cfg.get("warmup_steps", 200)

    if args.only_detail and not args.detail_pack:
        raise SystemExit("--only-detail needs --detail-pack")
    if not args.only_detail and not args.pack:
        raise SystemExit("--pack is required (unless --only-detail)")
    has_detail = False
    if args.pack:
        pack = np.load(args.pack)
        meta = json.loads(str(pack["meta"]))
        if cfg.get("coarse_norm") and meta["coarse_norm"] != cfg["coarse_norm"]:
            raise SystemExit("the pack was normalised with other statistics than the model's")
        coarse = torch.from_numpy(load_coarse(pack)).to(dev)  # f16, stays on the device
        has_detail = "detail_input" in pack.files and "detail_target" in pack.files
        if has_detail:
            d_in = torch.from_numpy(pack["detail_input"].astype(np.float16)).to(dev)
            d_tg = torch.from_numpy(pack["detail_target"].astype(np.float16)).to(dev)
    if args.detail_pack:
        from safetensors.torch import load_file
        dp = load_file(args.detail_pack)
        d_in, d_tg = dp["detail_input"].half().to(dev), dp["detail_target"].half().to(dev)
        has_detail = True
    n_shapes = d_in.shape[0] if args.only_detail else coarse.shape[0]
    valid = None
    if args.valid and not args.only_detail:
        valid = torch.from_numpy(load_coarse(np.load(args.valid))).to(dev)
    d_valid = None
    if args.detail_valid:
        from safetensors.torch import load_file
        dv = load_file(args.detail_valid)
        d_valid = (dv["detail_input"].half().to(dev), dv["detail_target"].half().to(dev))
    print(f"data: {n_shapes} shapes "
          f"{tuple(d_in.shape[1:]) if args.only_detail else tuple(coarse.shape[1:])}, detail "
          f"{'%d shapes' % d_in.shape[0] if has_detail else 'none (decoder frozen)'}; "
          f"init {args.init} at step {step0}", flush=True)

    net = M.ShapeModel(cfg)
    net.load_state_dict(live, strict=True)
    net.to(dev).train()
    if not has_detail:
        net.detail.requires_grad_(False)
    if args.only_detail:
        net.unet.requires_grad_(False)
        net.encoder.requires_grad_(False)
    params = [(k, p) for k, p in net.named_parameters() if p.requires_grad]
    shadow = {k: ema_init[k].to(dev).float().clone() for k, _ in net.named_parameters()}
    opt = torch.optim.AdamW([p for _, p in params], lr=lr, betas=(beta1, beta2), eps=eps_adam,
                            weight_decay=args.weight_decay, foreach=cuda)
    if moments:
        for k, p in params:
            m, v = moments[k]
            opt.state[p] = {"step": torch.tensor(float(adam_step0)),
                            "exp_avg": m.to(dev).float().clone(),
                            "exp_avg_sq": v.to(dev).float().clone()}
        print(f"adam moments restored (step {step0}, adam step {adam_step0})", flush=True)
    if args.resume and ckpt_state.get("rng"):
        dev_gen.set_state(torch.frombuffer(bytearray(base64.b64decode(ckpt_state["rng"])),
                                           dtype=torch.uint8).clone())
        print(f"resumed {args.out} at step {step0} (run step {steps_before})", flush=True)

    unet, encoder, detail = net.unet, net.encoder, net.detail
    if args.compile:
        unet, encoder = torch.compile(unet), torch.compile(encoder)
        detail = torch.compile(detail)

    # engine/src/diffusion/schedule.rs `Prediction`: eps (absent) or v. The validation loss
    # below stays the eps-MSE (a v-model's output converted), comparable across both.
    v_model = cfg["schedule"].get("prediction", "epsilon") == "v"
    abar = torch.tensor(linear_alphas_cumprod(cfg["schedule"]), dtype=torch.float64)
    sqrt_ab = abar.sqrt().float().to(dev)
    sqrt_1mab = (1.0 - abar).sqrt().float().to(dev)
    sampler = TimestepSampler({"kind": "weighted", "small_t_max": args.small_t_max,
                               "small_t_prob": args.small_t_prob},
                              cfg["schedule"]["num_train_timesteps"])
    amp = cuda and args.amp == "bf16"

    def ema_view():
        """The U-Net and encoder with the EMA weights (copies; the live ones stay)."""
        import copy
        u, e = copy.deepcopy(net.unet), copy.deepcopy(net.encoder)
        u.load_state_dict({k[5:]: v for k, v in shadow.items() if k.startswith("unet.")})
        e.load_state_dict({k[8:]: v for k, v in shadow.items() if k.startswith("encoder.")})
        return u.eval(), e.eval()

    def detail_valid_loss(dec):
        """Mean detail MSE over the validation pack (chunks of 16 shapes)."""
        total, n = 0.0, 0
        with torch.no_grad():
            for i in range(0, d_valid[0].shape[0], 16):
                x, y = d_valid[0][i:i + 16].float(), d_valid[1][i:i + 16].float()
                total += F.mse_loss(dec(x), y, reduction="sum").item()
                n += y.numel()
        return total / n

    def ema_detail():
        import copy
        d = copy.deepcopy(net.detail)
        d.load_state_dict({k[7:]: v for k, v in shadow.items() if k.startswith("detail.")})
        return d.eval()

    vlog = vfile = None
    if args.resume and main_process:
        for name in ("losses.csv", "valid.csv"):
            drop_rows_after(os.path.join(args.out, name), step0)
    if (valid is not None or d_valid is not None) and main_process:
        vlog, vfile = open_log(os.path.join(args.out, "valid.csv"),
                               ["step", "weights",
                                "valid_loss_detail" if args.only_detail else "valid_loss_eps",
                                "elapsed_secs"], args.resume)

    valid_secs = [0.0]

    def validate(step, which):
        tv = time.time()
        if args.only_detail:
            v = detail_valid_loss(ema_detail() if which == "ema" else net.detail.eval())
        elif which == "ema":
            u, e = ema_view()
            v = validation_loss(u, e, valid, sqrt_ab, sqrt_1mab, amp, v_model=v_model)
        else:
            u, e = net.unet.eval(), net.encoder.eval()
            v = validation_loss(u, e, valid, sqrt_ab, sqrt_1mab, amp, v_model=v_model)
        net.train()
        vlog.writerow([step, which, f"{v:.7g}", f"{wall_before + time.time() - t_start:.1f}"])
        vfile.flush()
        name = "loss_detail" if args.only_detail else "loss_eps"
        print(f"validation step {step} {which}: {name} {v:.4f}", flush=True)
        valid_secs[0] += time.time() - tv
        return v

    writer = log = None
    if main_process:
        writer, log = open_log(os.path.join(args.out, "losses.csv"),
                               ["step", "loss_eps", "loss_detail", "grad_norm", "lr",
                                "elapsed_secs"], args.resume)

    def out_config(step, local, loop_secs):
        """The model config with this run's training record (``gpu_run``: the whole run,
        across resumes)."""
        out_cfg = json.loads(json.dumps(cfg))
        record = out_cfg.get("training") if isinstance(out_cfg.get("training"), dict) else {}
        record = dict(record)
        record.update({
            "batch_size": b * world, "step": step, "weights": args.export,
            "train_shapes": n_shapes,
            "gpu_run": {"init": origin_init, "init_step": origin_step,
                        "steps": steps_before + local,
                        "device": torch.cuda.get_device_name(dev) if cuda else "cpu",
                        "lr": lr, "amp": args.amp if cuda else "none",
                        "secs": round(secs_before + loop_secs, 1),
                        "detail_trained": has_detail, "only_detail": args.only_detail,
                        "processes": world},
        })
        out_cfg["training"] = record
        return out_cfg

    def export(folder, source, out_cfg):
        os.makedirs(folder, exist_ok=True)
        from safetensors.torch import save_file
        dt = torch.float16 if args.dtype == "f16" else torch.float32
        tensors = {}
        for k, p in net.named_parameters():
            v = shadow[k] if source == "ema" else p.detach()
            tensors[k] = v.to(dt).contiguous().cpu()
        save_file(tensors, os.path.join(folder, ".model.safetensors.tmp"))
        os.replace(os.path.join(folder, ".model.safetensors.tmp"),
                   os.path.join(folder, "model.safetensors"))
        c = dict(out_cfg)
        c["training"] = dict(out_cfg["training"], weights=source)
        write_json_atomic(os.path.join(folder, "config.json"), c)

    def save_checkpoint(step, local, loop_secs, out_cfg):
        """OUT/checkpoint as a whole: written to OUT/.checkpoint.tmp, then swapped in."""
        from safetensors.torch import save_file
        final = os.path.join(args.out, CKPT_DIR)
        tmp = os.path.join(args.out, "." + CKPT_DIR + ".tmp")
        old = final + ".old"
        shutil.rmtree(tmp, ignore_errors=True)
        os.makedirs(tmp)
        tensors = {}
        for k, p in net.named_parameters():
            tensors["p." + k] = p.detach().float().contiguous().cpu()
            tensors["ema." + k] = shadow[k].float().contiguous().cpu()
        adam_step = None
        for k, p in params:
            st = opt.state.get(p)
            if st and "exp_avg" in st:
                tensors["m." + k] = st["exp_avg"].float().contiguous().cpu()
                tensors["v." + k] = st["exp_avg_sq"].float().contiguous().cpu()
                adam_step = int(float(st["step"]))
        save_file(tensors, os.path.join(tmp, "checkpoint.safetensors"))
        state = {
            "step": step,
            "adam_step": adam_step if adam_step is not None else adam_step0,
            "rng": base64.b64encode(dev_gen.get_state().cpu().numpy().tobytes()).decode(),
            "run": {"init": origin_init, "init_step": origin_step,
                    "steps": steps_before + local, "secs": round(secs_before + loop_secs, 1),
                    "wall_secs": round(wall_before + time.time() - t_start, 1)},
            "train": {"batch_size": b * world, "processes": world, "warmup_steps": warmup_global, "run_warmup": args.warmup,
                      "grad_clip": args.grad_clip, "ema_decay": ema_decay, "seed": args.seed,
                      "adamw": {"lr": lr, "beta1": beta1, "beta2": beta2, "eps": eps_adam,
                                "weight_decay": args.weight_decay},
                      "timesteps": {"kind": "weighted", "small_t_max": args.small_t_max,
                                    "small_t_prob": args.small_t_prob},
                      "detail_batch": args.detail_batch, "only_detail": args.only_detail},
            "model": out_cfg,
        }
        write_json_atomic(os.path.join(tmp, "checkpoint.json"), state)
        if os.path.exists(final):
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)

    def checkpoint_and_export(step, local, loop_secs):
        out_cfg = out_config(step, local, loop_secs)
        export(os.path.join(args.out, "model"), args.export, out_cfg)
        if args.export_live_too:
            export(os.path.join(args.out, "model_live"), "live", out_cfg)
        if args.checkpoint_minutes > 0:
            save_checkpoint(step, local, loop_secs, out_cfg)

    budget = args.minutes * 60.0
    export_margin = 20.0
    b = args.batch
    step = step0
    local = 0
    step_times = []
    validating = (valid is not None or d_valid is not None) and main_process
    nets = StepNets(unet, encoder, detail)
    if world > 1:
        nets = DistributedDataParallel(nets, device_ids=[dev.index] if cuda else None)
    lo, hi = rank * b, (rank + 1) * b

    def all_agree_to_stop(local_stop):
        """True when any process wants to stop (every process calls this each step)."""
        if world == 1:
            return local_stop
        flag = torch.tensor([1.0 if local_stop else 0.0], device=dev)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item() > 0)

    def global_mean(v):
        """``v`` (a 0-d tensor) averaged over the processes, for the logs."""
        if world == 1:
            return v
        v = v.detach().clone()
        dist.all_reduce(v)
        return v / world

    if validating:
        validate(step, "live")
        export_margin += 10.0
        valid_secs[0] = 0.0
    t_loop = time.time()
    ckpt_every = args.checkpoint_minutes * 60.0
    last_ckpt = time.time()
    while True:
        elapsed = time.time() - t_start
        per_step = (sum(step_times[-20:]) / len(step_times[-20:])) if step_times else 0.0
        if all_agree_to_stop(stop["signal"] is not None
                             or (args.steps and local >= args.steps)
                             or (not args.steps and elapsed + per_step + export_margin > budget)):
            break
        ts = time.time()
        # The whole step's draws (all processes alike), then this process's slice.
        x0 = x_t = t = w = noise = d_batch = didx = None
        if not args.only_detail:
            idx = torch.randint(0, n_shapes, (b * world,), generator=dev_gen, device=dev)
            t, w = sampler.sample(b * world, dev_gen, dev)
            noise = torch.randn((b * world,) + tuple(coarse.shape[1:]), generator=dev_gen,
                                device=dev)
            idx, t, w, noise = idx[lo:hi], t[lo:hi], w[lo:hi], noise[lo:hi]
            x0 = coarse[idx].float()
            x_t = (sqrt_ab[t].view(-1, 1, 1, 1, 1) * x0
                   + sqrt_1mab[t].view(-1, 1, 1, 1, 1) * noise)
        if has_detail:
            k = b if args.only_detail else min(args.detail_batch, b)
            didx = torch.randint(0, d_in.shape[0], (k * world,), generator=dev_gen, device=dev)
            didx = didx[rank * k:(rank + 1) * k]
            d_batch = d_in[didx].float()
        eps, pred = nets(x0, x_t, None if t is None else t.float(), d_batch, amp)
        loss_eps = torch.zeros((), device=dev)
        if eps is not None:
            target = noise if not v_model else (sqrt_ab[t].view(-1, 1, 1, 1, 1) * noise
                                                 - sqrt_1mab[t].view(-1, 1, 1, 1, 1) * x0)
            per_item = (eps.float() - target).pow(2).flatten(1).mean(1)
            loss_eps = (per_item * w).mean()
        loss = loss_eps
        loss_detail = torch.zeros((), device=dev)
        if pred is not None:
            loss_detail = F.mse_loss(pred.float(), d_tg[didx].float())
            loss = loss + loss_detail
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad for _, p in params if p.grad is not None]
        gnorm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        scale = torch.where(gnorm > args.grad_clip, args.grad_clip / gnorm.clamp_min(1e-30),
                            torch.ones_like(gnorm))
        torch._foreach_mul_(grads, scale)
        step += 1
        local += 1
        step_lr = lr * min(1.0, step / max(1, warmup_global))
        if args.warmup > 0:
            step_lr *= min(1.0, (steps_before + local) / args.warmup)
        for group in opt.param_groups:
            group["lr"] = step_lr
        opt.step()
        d = min(ema_decay, (1.0 + (step - 1)) / (10.0 + (step - 1)))
        with torch.no_grad():
            live_t = [p.detach() for _, p in params]
            sh = [shadow[k] for k, _ in params]
            torch._foreach_mul_(sh, d)
            torch._foreach_add_(sh, live_t, alpha=1.0 - d)
        logging = local % args.log_every == 0 or local <= 3 or args.steps
        printing = local % (args.log_every * 4) == 0 or local <= 3
        if logging or printing:
            # the whole step's losses (every process takes part: the condition is the same)
            loss_eps, loss_detail = global_mean(loss_eps), global_mean(loss_detail)
        if logging and main_process:
            writer.writerow([step, f"{loss_eps.item():.7g}", f"{loss_detail.item():.7g}",
                             f"{gnorm.item():.7g}", f"{step_lr:.7g}",
                             f"{wall_before + time.time() - t_start:.1f}"])
            log.flush()
        if validating and local % args.valid_every == 0:
            validate(step, "live")
        if cuda and local <= 2:
            torch.cuda.synchronize()
        step_times.append(time.time() - ts)
        if printing and main_process:
            print(f"step {step} loss_eps {loss_eps.item():.4f} detail {loss_detail.item():.4f} "
                  f"gnorm {gnorm.item():.3f} lr {step_lr:.2e} "
                  f"{time.time() - t_start:.0f}s", flush=True)
        if main_process and ckpt_every > 0 and time.time() - last_ckpt >= ckpt_every:
            tc = time.time()
            log.flush()
            checkpoint_and_export(step, local, time.time() - t_loop - valid_secs[0])
            valid_secs[0] += time.time() - tc  # not training time
            last_ckpt = time.time()
            print(f"checkpoint at step {step} ({time.time() - tc:.1f}s)", flush=True)
    if cuda:
        torch.cuda.synchronize()
    loop_secs = time.time() - t_loop - valid_secs[0]
    if not main_process:
        dist.barrier()
        dist.destroy_process_group()
        return
    log.close()
    final_valid = {}
    if validating:
        final_valid = {"live": validate(step, "live"), "ema": validate(step, "ema")}
        vfile.close()

    checkpoint_and_export(step, local, loop_secs)
    shapes_per_s = local * b * world / loop_secs if loop_secs > 0 else 0.0
    summary = {"steps": local, "final_step": step, "batch": b * world, "processes": world,
               "loop_secs": loop_secs,
               "run_steps": steps_before + local, "stopped_by_signal": stop["signal"],
               "steps_per_s": local / loop_secs if loop_secs > 0 else 0.0,
               "shapes_per_s": shapes_per_s, "device": torch.cuda.get_device_name(dev) if cuda else "cpu",
               "last_loss_eps": float(loss_eps.item()) if local else None,
               "valid_loss_eps": final_valid, "total_secs": time.time() - t_start}
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(f"done: {local} steps in {loop_secs:.1f}s ({summary['steps_per_s']:.2f} steps/s, "
          f"{shapes_per_s:.1f} shapes/s), exported {args.export} weights to "
          f"{os.path.join(args.out, 'model')}", flush=True)
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
