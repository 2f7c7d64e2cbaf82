#!/usr/bin/env python3
"""A LoRA adapter on the shipped backbone written in PEFT's names, read back by plain NumPy and by
lvla, with the same action chunks before and after.

A 'lora' adapter file holds exactly PEFT's `<module>.lora_A.weight` (r, in) and
`<module>.lora_B.weight` (out, r) tensors with metadata {"format": "pt"}: what
`safetensors.torch.load_file` returns is a PEFT state dict. Here the file is parsed with NumPy
alone, to show there is nothing lvla-specific in it.

    PYTHONPATH=build/test/python python3 examples/python/peft_roundtrip.py --out /tmp/adapter.safetensors
"""
import argparse
import json
import pathlib
import struct

import numpy as np

import lvla

DATA = pathlib.Path(__file__).resolve().parents[2] / "data"


def read_safetensors(path):
    """{name: array} and the metadata of a safetensors file, with NumPy only."""
    raw = pathlib.Path(path).read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    meta = header.pop("__metadata__", {})
    dtypes = {"F32": np.float32, "F64": np.float64}
    tensors = {}
    for name, t in header.items():
        begin, end = t["data_offsets"]
        tensors[name] = np.frombuffer(raw[8 + n + begin:8 + n + end], dtype=dtypes[t["dtype"]]).reshape(t["shape"])
    return tensors, meta


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backbone", default=str(DATA / "backbone.safetensors"))
    ap.add_argument("--out", default="adapter_model.safetensors", help="the adapter file to write")
    ap.add_argument("--rank", type=int, default=8)
    args = ap.parse_args()

    policy = lvla.Policy.from_backbone(args.backbone, adapter="lora", rank=args.rank, seed=0)
    # A fresh LoRA is a no-op (B = 0, as PEFT initialises it); give B values, as training would.
    rng = np.random.default_rng(0)
    for name, t in policy.adapter_tensors().items():
        if name.endswith(".lora_B.weight"):
            t[...] = rng.normal(0.0, 0.02, t.shape)  # a view: this writes into the policy
    policy.save_adapters(args.out)

    tensors, meta = read_safetensors(args.out)
    assert meta["format"] == "pt", meta
    assert all(k.endswith((".lora_A.weight", ".lora_B.weight")) for k in tensors), sorted(tensors)[:4]
    for name, t in policy.adapter_tensors().items():
        assert np.array_equal(tensors[name], t), name
    print("peft_roundtrip: first tensors:", ", ".join(f"{k} {tuple(v.shape)}" for k, v in sorted(tensors.items())[:2]))

    # A second policy on the same backbone loads the file and samples the same chunks.
    again = lvla.Policy.from_backbone(args.backbone, adapter="lora", rank=args.rank, seed=1)
    again.load_adapters(args.out)
    with lvla.sim.Env("pick_up_red_cube", image_size=policy.image_size) as env:
        obs, _ = env.reset(seed=0)
        a = policy.act(obs["agentview_rgb"], env.instruction, obs["state"], rng=3)
        b = again.act(obs["agentview_rgb"], env.instruction, obs["state"], rng=3)
    assert np.array_equal(a.view(np.uint32), b.view(np.uint32))
    print(f"peft_roundtrip: {len(tensors)} tensors in PEFT's names, reloaded bit for bit "
          f"(rank {args.rank}, {sum(t.size for t in tensors.values())} parameters, {args.out})")


if __name__ == "__main__":
    main()
