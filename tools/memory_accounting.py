#!/usr/bin/env python3
"""Replay memory per task, by accounting: the prefix cache of LifelongVLA against raw replay, for
a policy checkpoint of ours and for the paper's scale (pi0 on LIBERO), and what the paper's Table 3
figures imply.

The bytes of one entry follow the library's own counting (PrefixCacheEntry::bytes and
RawSampleEntry::bytes in include/lvla/replay/): a cache entry holds h_pre (T_pre x C values in its
precision; INT8 adds a 4-byte scale per token), the prefix mask (1 byte per token), and the state,
the action chunk and the gate context (4 bytes per value); a raw entry holds the camera images
(1 byte per pixel channel), the instruction's token ids (4 bytes each), the state and the action
chunk. A task keeps min(c_t, |Omega_t|) entries (the paper's quota c_t = 50).

Usage: memory_accounting.py CHECKPOINT [--quota 50] [--out FILE.json]
Prints a markdown report; --out also writes every figure as JSON. Exit 2 on a bad checkpoint.
"""
import argparse
import json
import os
import struct
import sys

MIB = float(1 << 20)

# pi0 (Black et al. 2024) as openpi configures it for LIBERO: PaliGemma's SigLIP So400m/14 at 224 x 224
# gives (224 / 14)^2 = 256 tokens per image, Gemma 2B has width 2048, the instruction takes up to 48
# tokens; actions and state are padded to 32 dimensions, the chunk has 50 steps; LIBERO renders an
# agent-view and a wrist camera.
PI0 = {"cameras": 2, "image_side": 224, "image_tokens_per_camera": 256, "text_tokens": 48, "width": 2048,
       "state_dim": 32, "horizon": 50, "action_dim": 32, "context_dim": 2048}

# The paper's Table 3: memory cost per task (its unit is written MiB) and trainable parameters.
PAPER_TABLE3 = [
    ("Ours (raw data replay)", 167.62, 49.99e6),
    ("Ours (single LoRA)", 95.70, 49.99e6),
    ("Ours (latent replay + dual LoRA)", 95.70, 99.97e6),
    ("LwF-LoRA", 99.98, 49.99e6),
    ("AtomicVLA", 452.98, 226.49e6),
    ("Info-VLA", 138.32, 49.99e6),
]

VALUE_BYTES = {"F32": 4, "BF16": 2, "INT8": 1}


class BadCheckpoint(Exception):
    pass


def read_config(path):
    """The PolicyConfig JSON in a safetensors checkpoint's metadata (lvla.config)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) != 8:
                raise BadCheckpoint(f"{path}: shorter than a safetensors header")
            n = struct.unpack("<Q", head)[0]
            size = os.path.getsize(path)
            if n == 0 or n > size - 8:
                raise BadCheckpoint(f"{path}: its header length {n} does not fit the file ({size} bytes)")
            header = json.loads(f.read(n))
    except OSError as e:
        raise BadCheckpoint(f"cannot read {path}: {e.strerror}")
    except (ValueError, UnicodeDecodeError) as e:
        raise BadCheckpoint(f"{path}: its header is not valid JSON ({e})")
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or "lvla.config" not in meta:
        raise BadCheckpoint(f"{path} is not an lvla policy checkpoint (no 'lvla.config' in its metadata)")
    try:
        cfg = json.loads(meta["lvla.config"])
        for key in ("image_size", "patch", "cameras", "max_text_tokens", "width", "state_dim", "horizon", "action_dim"):
            if not isinstance(cfg.get(key), int) or cfg[key] <= 0:
                raise BadCheckpoint(f"{path}: lvla.config has no positive integer '{key}'")
    except ValueError as e:
        raise BadCheckpoint(f"{path}: lvla.config is not valid JSON ({e})")
    return cfg


def cache_entry_bytes(tokens, width, state_dim, horizon, action_dim, context_dim, precision):
    values = tokens * width * VALUE_BYTES[precision]
    scales = 4 * tokens if precision == "INT8" else 0
    return values + scales + tokens + 4 * (state_dim + horizon * action_dim + context_dim)


def raw_entry_bytes(cameras, side, text_tokens, state_dim, horizon, action_dim):
    return cameras * side * side * 3 + 4 * text_tokens + 4 * (state_dim + horizon * action_dim)


def report(cfg, quota):
    ours_tokens = cfg["cameras"] * (cfg["image_size"] // cfg["patch"]) ** 2 + cfg["max_text_tokens"]
    scales = {
        "ours": dict(tokens=ours_tokens, width=cfg["width"], state_dim=cfg["state_dim"], horizon=cfg["horizon"],
                     action_dim=cfg["action_dim"], context_dim=cfg["width"], cameras=cfg["cameras"],
                     side=cfg["image_size"], text_tokens=cfg["max_text_tokens"]),
        "pi0_libero": dict(tokens=PI0["cameras"] * PI0["image_tokens_per_camera"] + PI0["text_tokens"],
                           width=PI0["width"], state_dim=PI0["state_dim"], horizon=PI0["horizon"],
                           action_dim=PI0["action_dim"], context_dim=PI0["context_dim"], cameras=PI0["cameras"],
                           side=PI0["image_side"], text_tokens=PI0["text_tokens"]),
    }
    out = {"quota": quota, "scales": {}}
    for name, s in scales.items():
        entry = {"prefix_tokens": s["tokens"], "width": s["width"], "cache_bytes_per_sample": {},
                 "cache_mib_per_task": {}}
        for p in VALUE_BYTES:
            b = cache_entry_bytes(s["tokens"], s["width"], s["state_dim"], s["horizon"], s["action_dim"],
                                  s["context_dim"], p)
            entry["cache_bytes_per_sample"][p] = b
            entry["cache_mib_per_task"][p] = b * quota / MIB
        raw = raw_entry_bytes(s["cameras"], s["side"], s["text_tokens"], s["state_dim"], s["horizon"], s["action_dim"])
        entry["raw_bytes_per_sample"] = raw
        entry["raw_mib_per_task"] = raw * quota / MIB
        entry["cache_over_raw"] = {p: entry["cache_bytes_per_sample"][p] / raw for p in VALUE_BYTES}
        out["scales"][name] = entry
    # what the paper's figures imply at the same quota
    implied = []
    for label, mib, params in PAPER_TABLE3:
        implied.append({"row": label, "mib_per_task": mib, "trainable": params,
                        "two_bytes_per_trainable_in_mb": 2 * params / 1e6,
                        "bytes_per_sample_at_quota": mib * MIB / quota})
    out["paper_table3"] = implied
    pi = scales["pi0_libero"]
    out["paper_cache_tokens_at_bf16"] = 95.70 * MIB / quota / (2 * pi["width"])
    return out


def markdown(r):
    lines = []
    q = r["quota"]
    lines.append(f"Replay memory per task at the quota c_t = {q} (MiB = 2^20 bytes)\n")
    lines.append("| scale | prefix tokens x width | raw entry | raw / task | cache F32 / task | cache BF16 / task "
                 "| cache INT8 / task | cache / raw (F32, BF16, INT8) |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for name, e in r["scales"].items():
        c = e["cache_mib_per_task"]
        ratio = ", ".join(f"{e['cache_over_raw'][p]:.2f}" for p in ("F32", "BF16", "INT8"))
        lines.append(f"| {name} | {e['prefix_tokens']} x {e['width']} | {e['raw_bytes_per_sample']:,} B "
                     f"| {e['raw_mib_per_task']:.2f} | {c['F32']:.2f} | {c['BF16']:.2f} | {c['INT8']:.2f} | {ratio} |")
    lines.append("\nThe paper's Table 3, and what each figure means per cached sample at the same quota\n")
    lines.append("| row | MiB / task | trainable | 2 bytes x trainable (MB) | bytes per sample at the quota |")
    lines.append("|---|---|---|---|---|")
    for row in r["paper_table3"]:
        lines.append(f"| {row['row']} | {row['mib_per_task']:.2f} | {row['trainable'] / 1e6:.2f}M "
                     f"| {row['two_bytes_per_trainable_in_mb']:.2f} | {row['bytes_per_sample_at_quota']:,.0f} |")
    lines.append(f"\n95.70 MiB / task as a BF16 prefix cache of width 2048 holds "
                 f"{r['paper_cache_tokens_at_bf16']:.0f} tokens per sample (pi0 on LIBERO: "
                 f"{r['scales']['pi0_libero']['prefix_tokens']}).")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a policy checkpoint (e.g. data/backbone.safetensors)")
    ap.add_argument("--quota", type=int, default=50, help="cached samples per task, c_t (default 50, the paper's)")
    ap.add_argument("--out", help="also write the figures as JSON here (atomically)")
    a = ap.parse_args()
    if a.quota <= 0:
        print("memory_accounting: --quota must be > 0", file=sys.stderr)
        return 2
    try:
        cfg = read_config(a.checkpoint)
    except BadCheckpoint as e:
        print(f"memory_accounting: {e}", file=sys.stderr)
        return 2
    r = report(cfg, a.quota)
    r["checkpoint"] = a.checkpoint
    print(markdown(r))
    if a.out:
        tmp = f"{a.out}.tmp.{os.getpid()}"
        with open(tmp, "w") as f:
            json.dump(r, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
