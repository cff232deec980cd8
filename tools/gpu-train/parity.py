"""Checks that a compact model file computes the same in PyTorch (this kit) and in candle
(`matany`): both run one seeded batch, and the largest difference of the word encoder's
context and of the U-Net's output is printed and must stay within `--tolerance` of the
output's scale. Run before shipping weights trained with tools/gpu-train/train.py.

    cargo build --release -p matany-models --example compact_forward
    python3 tools/gpu-train/parity.py estimator models/compact/estimator.safetensors

Exit code 0 when they agree, 1 when they do not.
"""
import argparse
import os
import subprocess
import sys
import tempfile

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compact_torch as ct  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["estimator", "refiner"])
    p.add_argument("model")
    p.add_argument("--binary", default="target/release/examples/compact_forward")
    p.add_argument("--size", type=int, default=32)
    p.add_argument("--batch", type=int, default=2)
    p.add_argument("--tolerance", type=float, default=1e-4)
    a = p.parse_args()
    torch.manual_seed(0)
    model = ct.load(a.role, a.model).eval()
    channels = 16 if a.role == "estimator" else 21
    sample = torch.randn(a.batch, channels, a.size, a.size)
    t = torch.tensor([999.0, 400.0][: a.batch] + [999.0] * max(0, a.batch - 2))
    vocab = model.text.words.num_embeddings
    ids = torch.randint(0, vocab, (a.batch, ct.MAX_WORDS))
    ids[:, 5:] = 0
    with torch.no_grad():
        ctx = model.text(ids)
        out = model.unet(sample, t, ctx)
    with tempfile.TemporaryDirectory() as d:
        src, dst = os.path.join(d, "in.safetensors"), os.path.join(d, "out.safetensors")
        ct.write_safetensors(src, {"sample": sample.numpy(), "t": t.numpy(), "tokens": ids.numpy().astype(np.uint32)})
        subprocess.run([a.binary, a.role, a.model, src, dst], check=True)
        theirs = ct.read_safetensors(dst)
    worst = 0.0
    for name, ours in (("context", ctx.numpy()), ("out", out.numpy())):
        diff = float(np.abs(theirs[name] - ours).max())
        scale = float(np.abs(ours).max())
        print(f"{name}: largest difference {diff:.3g} (largest value {scale:.3g})")
        worst = max(worst, diff / max(scale, 1e-6))
    ok = worst <= a.tolerance
    print("agree" if ok else f"DISAGREE: {worst:.3g} relative > {a.tolerance}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
