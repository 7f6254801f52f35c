#!/usr/bin/env python3
"""Pack the preprocessed training cache into one small file for a GPU session.

Reads a split file of the engine's dataset cache (``engine/src/data/cache.rs``):

    bytes 0..8    magic ``CNSSHAPE``
    bytes 8..12   format version, u32 little-endian (2, ``CACHE_FORMAT_VERSION`` of engine/src/data/cache.rs)
    bytes 12..20  header length H, u64 little-endian
    bytes 20..20+H  JSON header (``CacheHeader``), space padded
    then          records * record_len f32 little-endian

Each record is the raw coarse volume ``coarse_shape`` ([8, 16, 16, 16], channel-major)
followed by the fine details of every finer level, coarsest first ([7, 32, 32, 32]).

Writes ``bench_pack.npz`` (a zip of .npy members, LZMA-compressed; ``numpy.load`` reads it)
with

* ``coarse_f16_planes``: uint8 [2, N * 8 * 16^3], the little-endian bytes of a float16
  [N, 8, 16, 16, 16] array split into low and high byte planes (byte shuffling makes the
  file ~20% smaller): the training split's coarse volumes normalised per channel with the
  model config's ``coarse_norm`` (the diffusion's x0, what ``ShapeSplit::batch`` gives the
  Rust trainer). :func:`load_coarse` undoes the shuffle. Normalised values below
  ``--flush`` (default 2^-9 = 0.002 of a channel's std, a fifth of the smallest diffusion
  noise, sqrt(beta_0) = 0.01) are stored as 0: they are mostly wavelet round-off far from
  the surface, and they cost entropy (the bench training split: 41.1 MiB at 2^-9, 46.8 MiB
  at 2^-11, ~58 MiB exact);
* ``coarse_shape``: int64 [5], the array's shape;
* ``coarse_mean``, ``coarse_std``: the statistics used (float32, [8]);
* ``ids``: the shape ids, in file order;
* ``meta``: a JSON string (cache key, header fields, the model config's norms);
* no detail data: the level-0 detail bands are ~700 MB even in f16 (and the decoder's input,
  the inverse DWT of the coarse volume, would need the wavelet code ported too), far over the
  64 MiB a device run can carry, so the detail decoder stays CPU-trained; train.py trains it
  only from a pack that has ``detail_input`` and ``detail_target`` arrays.

The output is research-derived data (ShapeNet): keep it outside the repository's tracked
files (``/work/gpu_pack/``, linked or copied to ``gpu_pack/`` in the repo root, which
.gitignore lists).

Usage: ``python3 tools/gpu/pack_data.py CACHE_DIR MODEL_CONFIG OUT.npz``
(MODEL_CONFIG: a model folder's config.json or a checkpoint.json).
"""

import argparse
import json
import os
import struct
import sys
import zipfile

import numpy as np

MAGIC = b"CNSSHAPE"
PREAMBLE = 20


# engine/src/data/cache.rs CACHE_FORMAT_VERSION (2: voxel solids end at the grid's face).
CACHE_FORMAT_VERSION = 2


def read_header(path):
    """Returns (header dict, data offset in bytes) of a cache split file, checking it."""
    with open(path, "rb") as f:
        pre = f.read(PREAMBLE)
        if len(pre) < PREAMBLE or pre[:8] != MAGIC:
            raise ValueError(f"{path}: not a cns-edit shape cache file")
        (version,) = struct.unpack("<I", pre[8:12])
        if version != CACHE_FORMAT_VERSION:
            raise ValueError(
                f"{path}: cache format version {version}, expected {CACHE_FORMAT_VERSION}")
        (hlen,) = struct.unpack("<Q", pre[12:20])
        header = json.loads(f.read(hlen).decode("utf-8"))
    offset = PREAMBLE + hlen
    size = os.path.getsize(path)
    expected = offset + 4 * len(header["records"]) * header["record_len"]
    if size != expected:
        raise ValueError(f"{path}: {size} bytes, the header implies {expected}")
    return header, offset


def load_model_config(path):
    """The model config from a config.json or a checkpoint.json (its "model" object)."""
    with open(path) as f:
        cfg = json.load(f)
    return cfg["model"] if "model" in cfg and "unet" in cfg["model"] else cfg


def save_npz_lzma(path, arrays, compression=zipfile.ZIP_LZMA):
    """Writes ``arrays`` as an .npz whose members are LZMA-compressed (np.load reads it;
    ``compression=zipfile.ZIP_DEFLATED`` for a Python without the lzma module)."""
    tmp = path + ".tmp"
    with zipfile.ZipFile(tmp, "w", compression=compression) as zf:
        for name, arr in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
    os.replace(tmp, path)


def shuffle_f16(x):
    """float16 array -> uint8 [2, x.size] (low bytes, high bytes)."""
    return np.ascontiguousarray(x.astype("<f2").view(np.uint8).reshape(-1, 2).T)


def load_coarse(pack):
    """The normalised coarse volumes of an opened pack as float16 [N, 8, s, s, s]."""
    planes = pack["coarse_f16_planes"]
    shape = tuple(int(v) for v in pack["coarse_shape"])
    return np.ascontiguousarray(planes.T).view("<f2").reshape(shape)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("cache_dir", help="/work/.cache/cns-edit/<key>")
    ap.add_argument("model_config", help="config.json or checkpoint.json with coarse_norm")
    ap.add_argument("out", help="output .npz")
    ap.add_argument("--split", default="train", help="train or validation")
    ap.add_argument("--flush", type=float, default=2.0 ** -9,
                    help="store normalised |values| below this as 0 (0: exact f16)")
    ap.add_argument("--compression", choices=["lzma", "deflate"], default="lzma",
                    help="zip member compression (deflate: ~15%% larger, no lzma needed)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N records (tests)")
    args = ap.parse_args()

    path = os.path.join(args.cache_dir, f"{args.split}.bin")
    header, offset = read_header(path)
    cfg = load_model_config(args.model_config)
    norm = cfg.get("coarse_norm") or header["coarse_norm"]
    if norm != header["coarse_norm"]:
        print("note: the model's coarse_norm differs from the cache's; using the model's",
              file=sys.stderr)
    c, s = header["coarse_shape"][0], header["coarse_shape"][1]
    coarse_len = c * s ** 3
    rec_len = header["record_len"]
    n = len(header["records"])
    if args.limit:
        n = min(n, args.limit)
    data = np.memmap(path, dtype="<f4", mode="r", offset=offset, shape=(n, rec_len))

    mean = np.asarray(norm["mean"], np.float32).reshape(1, c, 1, 1, 1)
    std = np.asarray(norm["std"], np.float32).reshape(1, c, 1, 1, 1)
    coarse = np.empty((n, c, s, s, s), np.float16)
    for i0 in range(0, n, 256):
        raw = np.asarray(data[i0:i0 + 256, :coarse_len], np.float32).reshape(-1, c, s, s, s)
        v = (raw - mean) / std
        if args.flush > 0:
            v[np.abs(v) < args.flush] = 0.0
        coarse[i0:i0 + len(raw)] = v.astype(np.float16)

    out = {
        "coarse_f16_planes": shuffle_f16(coarse),
        "coarse_shape": np.asarray(coarse.shape, np.int64),
        "coarse_mean": mean.reshape(c),
        "coarse_std": std.reshape(c),
        "ids": np.asarray([r["id"] for r in header["records"][:n]]),
    }
    meta = {
        "cache_key": header["key"],
        "split": header["split"],
        "settings": header["settings"],
        "coarse_shape": header["coarse_shape"],
        "fine_shapes": header["fine_shapes"],
        "coarse_norm": norm,
        "fine_norm": cfg.get("fine_norm") or header["fine_norm"],
        "records": n,
        "flush": args.flush,
    }
    out["meta"] = np.asarray(json.dumps(meta))
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    save_npz_lzma(args.out, out, zipfile.ZIP_LZMA if args.compression == "lzma"
                  else zipfile.ZIP_DEFLATED)
    size = os.path.getsize(args.out)
    print(f"wrote {args.out}: {n} records (coarse only), {size / 2**20:.1f} MiB; "
          f"coarse mean {float(coarse.astype(np.float32).mean()):.4f} "
          f"std {float(coarse.astype(np.float32).std()):.4f}")


if __name__ == "__main__":
    main()
