"""PyTorch port of the engine's shape model (engine/src/model, engine/src/nn).

The modules mirror the Rust ones layer for layer, and their parameter names are the
safetensors names the Rust ``VarBuilder`` prefixes produce (``unet.input_blocks.1.0.conv1.weight``,
``encoder.levels.0.res.norm1.bias``, ``detail.conv_out.weight`` ...), so a model folder's
``model.safetensors`` loads with ``load_state_dict(strict=True)`` and a state dict saved from
here loads in ``ShapeModel::load``.

Semantics kept from the Rust side:

* Conv3d: weight ``[out, in, k, k, k]``, bias ``[out]``; "same" = stride 1, padding k // 2;
  "down" = stride 2, padding k // 2 (``Conv3dConfig::same`` / ``down``); 1^3 skip convs have
  padding 0. Zero padding, PyTorch's cross-correlation (candle's conv is the same).
* GroupNorm: eps 1e-5, biased variance, per-channel affine (``torch.nn.GroupNorm``).
* upsample_nearest2x: nearest, factor 2 on each axis (``F.interpolate(mode="nearest")``).
* Timestep embedding: ``cat(cos(t f), sin(t f))``, ``f_i = 10000^(-i / half)``, dim =
  ``model_channels``; then Linear -> SiLU -> Linear (``time_embed.0`` / ``time_embed.1``).
* ResBlock: ``h = conv1(silu(norm1(x)))``; ``h = norm2(h)``; if conditioned:
  ``h = h * (1 + scale) + shift`` with ``[scale, shift] = emb(silu(temb))``, then
  ``h = h * (1 + z_lin(z))``; ``h = conv2(silu(h))``; ``out = skip(x) + h``.
"""

import json
import math
import os

import torch
import torch.nn as nn
import torch.nn.functional as F

GN_EPS = 1e-5


def load_config(path):
    """The model config (dict) from a model folder, its config.json, or a checkpoint.json
    (whose "model" object is the config)."""
    if os.path.isdir(path):
        for name in ("config.json", "checkpoint.json"):
            if os.path.exists(os.path.join(path, name)):
                path = os.path.join(path, name)
                break
    with open(path) as f:
        cfg = json.load(f)
    if "unet" not in cfg and "model" in cfg:
        cfg = cfg["model"]
    return cfg


def conv3d(c_in, c_out, k, stride=1):
    """A Conv3d with the engine's padding rule (k // 2; 0 for 1^3 kernels)."""
    return nn.Conv3d(c_in, c_out, k, stride=stride, padding=k // 2, bias=True)


def group_norm(channels, groups):
    """The engine's GroupNorm (eps 1e-5, tensors ``weight`` and ``bias``)."""
    return nn.GroupNorm(groups, channels, eps=GN_EPS)


def timestep_embedding(t, dim, max_period=10000.0):
    """Sinusoidal embedding of ``t`` ([batch], float) as [batch, dim] (cos half, then sin)."""
    half = dim // 2
    i = torch.arange(half, device=t.device, dtype=torch.float32)
    freqs = torch.exp(-math.log(max_period) * i / half)
    args = t.float()[:, None] * freqs[None, :]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=1)
    if dim % 2 == 1:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=1)
    return emb


class ResBlock(nn.Module):
    """engine/src/model/resblock.rs ``ResBlock``."""

    def __init__(self, c_in, c_out, groups, cond_dims=None):
        super().__init__()
        self.norm1 = group_norm(c_in, groups)
        self.conv1 = conv3d(c_in, c_out, 3)
        self.conditioned = cond_dims is not None
        if self.conditioned:
            emb_dim, z_dim = cond_dims
            self.emb = nn.Linear(emb_dim, 2 * c_out)
            self.z = nn.Linear(z_dim, c_out)
        self.norm2 = group_norm(c_out, groups)
        self.conv2 = conv3d(c_out, c_out, 3)
        self.skip = conv3d(c_in, c_out, 1) if c_in != c_out else None

    def forward(self, x, emb=None, z=None):
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.norm2(h)
        if self.conditioned:
            ss = self.emb(F.silu(emb))
            scale, shift = ss.chunk(2, dim=1)
            h = h * (1.0 + scale[:, :, None, None, None]) + shift[:, :, None, None, None]
            zs = self.z(z)
            h = h * (1.0 + zs[:, :, None, None, None])
        h = self.conv2(F.silu(h))
        s = self.skip(x) if self.skip is not None else x
        return s + h


class Attention(nn.Module):
    """engine/src/model/attention.rs ``AttentionBlock``: self-attention over the cells."""

    def __init__(self, ch, groups, heads):
        super().__init__()
        self.norm = group_norm(ch, groups)
        self.qkv = conv3d(ch, 3 * ch, 1)
        self.proj_out = conv3d(ch, ch, 1)
        self.heads = heads

    def forward(self, x):
        b, c, d, h, w = x.shape
        n = d * h * w
        dh = c // self.heads
        qkv = self.qkv(self.norm(x)).reshape(b, 3, self.heads, dh, n)
        q = qkv[:, 0].transpose(2, 3)
        k = qkv[:, 1]
        v = qkv[:, 2].transpose(2, 3)
        weights = torch.softmax(q @ k / math.sqrt(dh), dim=-1)
        out = (weights @ v).transpose(2, 3).reshape(b, c, d, h, w)
        return x + self.proj_out(out)


class Upsample(nn.Module):
    """Nearest upsampling by 2, then the 3^3 conv (the U-Net's ``Layer::Up``)."""

    def __init__(self, ch):
        super().__init__()
        self.conv = conv3d(ch, ch, 3)

    def forward(self, x):
        return self.conv(F.interpolate(x, scale_factor=2, mode="nearest"))


class Block(nn.ModuleList):
    """Layers applied in order; residual blocks get the conditioning."""

    def forward(self, x, emb, z):
        for layer in self:
            x = layer(x, emb, z) if isinstance(layer, ResBlock) else layer(x)
        return x


class UpBlock(nn.Module):
    """An output block: ``0`` the res block, then (optional) ``1`` attention, then
    (optional) the upsampling conv at the next index.

    The Rust name of the upsampling conv is ``output_blocks.J.<i>.weight`` (no ``conv``
    level), so it is held directly as module ``<i>``.
    """

    def __init__(self, res, up_ch=None, attn=None):
        super().__init__()
        self.add_module("0", res)
        self.attn = None
        if attn is not None:
            self.add_module("1", attn)
            self.attn = "1"
        self.up = None
        if up_ch is not None:
            self.up = "2" if attn is not None else "1"
            self.add_module(self.up, conv3d(up_ch, up_ch, 3))

    def forward(self, x, emb, z):
        h = getattr(self, "0")(x, emb, z)
        if self.attn is not None:
            h = getattr(self, self.attn)(h)
        if self.up is not None:
            h = getattr(self, self.up)(F.interpolate(h, scale_factor=2, mode="nearest"))
        return h


class UNet(nn.Module):
    """engine/src/model/unet.rs ``UNet`` (guided-diffusion layout, DiffAE conditioning)."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        mc = cfg["model_channels"]
        ted = cfg["time_embed_dim"]
        g = cfg["groups"]
        cond = (ted, cfg["z_dim"])
        mults = cfg["channel_mult"]
        nrb = cfg["num_res_blocks"]
        attends = set(cfg.get("attention_levels", []))
        heads = cfg.get("attention_heads", 1)
        self.time_embed = nn.ModuleList([nn.Linear(mc, ted), nn.Linear(ted, ted)])

        self.input_blocks = nn.ModuleList([Block([conv3d(cfg["in_channels"], mc, 3)])])
        skips = [mc]
        ch = mc
        for level, mult in enumerate(mults):
            for _ in range(nrb):
                out = mult * mc
                layers = [ResBlock(ch, out, g, cond)]
                if level in attends:
                    layers.append(Attention(out, g, heads))
                self.input_blocks.append(Block(layers))
                ch = out
                skips.append(ch)
            if level + 1 < len(mults):
                self.input_blocks.append(Block([conv3d(ch, ch, 3, stride=2)]))
                skips.append(ch)
        middle = [ResBlock(ch, ch, g, cond), ResBlock(ch, ch, g, cond)]
        if len(mults) - 1 in attends:
            middle.insert(1, Attention(ch, g, heads))
        self.middle = Block(middle)
        self.output_blocks = nn.ModuleList()
        for level in reversed(range(len(mults))):
            for r in range(nrb + 1):
                skip = skips.pop()
                out = mults[level] * mc
                res = ResBlock(ch + skip, out, g, cond)
                ch = out
                up = ch if (level > 0 and r == nrb) else None
                attn = Attention(ch, g, heads) if level in attends else None
                self.output_blocks.append(UpBlock(res, up, attn))
        # Rust names: out.0 (norm), out.2 (conv); index 1 is the SiLU.
        self.out = nn.ModuleDict({"0": group_norm(ch, g), "2": conv3d(ch, cfg["in_channels"], 3)})

    def embed(self, t):
        """The timestep embedding MLP applied to ``t`` ([batch])."""
        e = timestep_embedding(t, self.cfg["model_channels"])
        return self.time_embed[1](F.silu(self.time_embed[0](e)))

    def features(self, x, t, z, j):
        """Runs up to and including output block ``j``: (F, emb, remaining skips)."""
        emb = self.embed(t)
        hs = []
        h = x
        for block in self.input_blocks:
            h = block(h, emb, z)
            hs.append(h)
        h = self.middle(h, emb, z)
        for block in self.output_blocks[: j + 1]:
            h = block(torch.cat([h, hs.pop()], dim=1), emb, z)
        return h, emb, hs

    def finish(self, h, emb, z, hs, j):
        """Completes a pass cut after output block ``j`` to the noise prediction."""
        for block in self.output_blocks[j + 1:]:
            h = block(torch.cat([h, hs.pop()], dim=1), emb, z)
        return self.out["2"](F.silu(self.out["0"](h)))

    def forward(self, x, t, z):
        last = len(self.output_blocks) - 1
        h, emb, hs = self.features(x, t, z, last)
        return self.finish(h, emb, z, hs, last)


class EncoderLevel(nn.Module):
    """One encoder level: ``res`` and, except on the last level, ``down``."""

    def __init__(self, c_in, c_out, groups, down):
        super().__init__()
        self.res = ResBlock(c_in, c_out, groups)
        self.down = conv3d(c_out, c_out, 3, stride=2) if down else None

    def forward(self, x):
        h = self.res(x)
        return self.down(h) if self.down is not None else h


class Encoder(nn.Module):
    """engine/src/model/encoder.rs ``Encoder``: coarse volume -> z."""

    def __init__(self, cfg):
        super().__init__()
        mc = cfg["model_channels"]
        self.conv_in = conv3d(cfg["in_channels"], mc, 3)
        ch = mc
        levels = []
        mults = cfg["channel_mult"]
        for level, mult in enumerate(mults):
            levels.append(EncoderLevel(ch, mult * mc, cfg["groups"], level + 1 < len(mults)))
            ch = mult * mc
        self.levels = nn.ModuleList(levels)
        self.norm = group_norm(ch, cfg["groups"])
        self.head = nn.Linear(ch, cfg["z_dim"])

    def forward(self, x):
        h = self.conv_in(x)
        for level in self.levels:
            h = level(h)
        h = F.silu(self.norm(h))
        return self.head(h.flatten(2).mean(2))


class DetailDecoder(nn.Module):
    """engine/src/model/detail.rs ``DetailDecoder``: coarse reconstruction -> detail bands."""

    def __init__(self, cfg):
        super().__init__()
        mc = cfg["model_channels"]
        self.conv_in = conv3d(cfg["in_channels"], mc, 3)
        self.blocks = nn.ModuleList(
            [ResBlock(mc, mc, cfg["groups"]) for _ in range(cfg["num_res_blocks"])])
        self.norm = group_norm(mc, cfg["groups"])
        self.conv_out = conv3d(mc, cfg["out_channels"], 3)

    def forward(self, x):
        h = self.conv_in(x)
        for b in self.blocks:
            h = b(h)
        return self.conv_out(F.silu(self.norm(h)))


class SketchLevel(nn.Module):
    """One sketch level: ``res`` and, except on the last level, ``up`` (after the upsampling)."""

    def __init__(self, ch, next_ch, groups):
        super().__init__()
        self.res = ResBlock(ch, ch, groups)
        self.up = conv3d(ch, next_ch, 3) if next_ch is not None else None

    def forward(self, x):
        h = self.res(x)
        if self.up is None:
            return h
        return self.up(F.interpolate(h, scale_factor=2, mode="nearest"))


class Sketch(nn.Module):
    """engine/src/model/sketch.rs ``Sketch``: z -> an estimate of the coarse volume."""

    def __init__(self, cfg, size):
        super().__init__()
        widths = [m * cfg["model_channels"] for m in cfg["channel_mult"]]
        self.base = size >> (len(widths) - 1)
        self.project = nn.Linear(cfg["z_dim"], widths[0] * self.base ** 3)
        self.levels = nn.ModuleList([
            SketchLevel(w, widths[i + 1] if i + 1 < len(widths) else None, cfg["groups"])
            for i, w in enumerate(widths)])
        self.norm = group_norm(widths[-1], cfg["groups"])
        self.conv_out = conv3d(widths[-1], cfg["out_channels"], 3)

    def forward(self, z):
        s = self.base
        h = self.project(z).reshape(z.shape[0], -1, s, s, s)
        for level in self.levels:
            h = level(h)
        return self.conv_out(F.silu(self.norm(h)))


class ShapeModel(nn.Module):
    """The networks under the prefixes ``unet``, ``encoder``, ``detail`` and, when the config
    has one, ``sketch``."""

    def __init__(self, cfg):
        super().__init__()
        self.config = cfg
        self.unet = UNet(cfg["unet"])
        self.encoder = Encoder(cfg["encoder"])
        self.detail = DetailDecoder(cfg["detail"])
        rep = cfg["representation"]
        self.sketch = (Sketch(cfg["sketch"], rep["resolution"] >> rep["levels"])
                       if cfg.get("sketch") else None)


def load_safetensors_state(path, prefix=""):
    """Tensors of a safetensors file as f32, keeping those starting with ``prefix`` (and
    stripping it), e.g. ``prefix="p."`` for a training checkpoint's live weights."""
    from safetensors.torch import load_file

    out = {}
    for k, v in load_file(path).items():
        if k.startswith(prefix):
            out[k[len(prefix):]] = v.float()
    return out


def load_model(model_dir, device="cpu"):
    """A :class:`ShapeModel` from a model folder (config.json + model.safetensors)."""
    cfg = load_config(model_dir)
    model = ShapeModel(cfg)
    state = load_safetensors_state(os.path.join(model_dir, "model.safetensors"))
    model.load_state_dict(state, strict=True)
    return model.to(device)
