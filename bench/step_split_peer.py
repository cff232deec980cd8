"""PyTorch's side of `crates/models/examples/step_split.rs`: the benchmark's training step
(compact estimator, 64², batch 4, MSE, AdamW) split into forward, backward and update, best
of N steps each, on the peer model of bench/runtime_peer.py.

Usage: python3 bench/step_split_peer.py CONFIG_JSON STEPS THREADS
"""
import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import runtime_peer as rp  # noqa: E402


def main():
    cfg, steps, threads = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = rp.TripleHeadUNet(cfg)
    model.train()
    x, t, ehs = rp.unet_inputs(cfg, 64, 4)
    target = torch.randn(4, 3 * cfg["out_channels"], 64, 64)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    best = [float("inf")] * 3
    for i in range(steps + 1):
        opt.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        loss = torch.nn.functional.mse_loss(model(x, t, ehs), target)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        if i:
            best = [min(b, d) for b, d in zip(best, (t1 - t0, t2 - t1, t3 - t2))]
    f, b, u = best
    print(f"PyTorch: forward {f:.4f} s, backward {b:.4f} s, update {u:.4f} s, step {f + b + u:.4f} s")


if __name__ == "__main__":
    main()
