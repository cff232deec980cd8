"""`matany train estimator|refiner` in PyTorch, for an accelerator: the same data (the shards
`matany dataset` writes), the same model and key names (compact_torch.py), the same objective
— v-prediction, the x₀ it implies under an L2 loss, the rendering loss (predicted and true
maps shaded by GGX under a random light, after x / (1 + x)), coverage-weighted — and the same
AdamW (weight decay 0.01, 200 warm-up steps, gradient norm clipped to 1, 20 % prompt dropout).
What differs: batches and noise come from torch's generator (a run is repeatable on one
machine, not bit for bit with the Rust trainer), prompt dropout and the rendering loss's light
are drawn per sample rather than per step, the batch is as large as the accelerator likes, and
a run stops after `--minutes` as well as after `--steps`.

    python3 tools/gpu-train/train.py estimator --data data/real1 -o runs/gpu \\
        --init models/compact/estimator.safetensors --timesteps final --minutes 6 --batch 128

Writes OUT/model.safetensors (f16, what `matany paint --model` and `matany eval --paint
--model` read beside refiner.safetensors) and OUT/loss.csv; then check it with parity.py.
"""
import argparse
import glob
import math
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compact_torch as ct  # noqa: E402

WARMUP_STEPS = 200


def signed(a, device):
    """u8 planes → [−1, 1] floats on the device."""
    return torch.from_numpy(np.array(a)).to(device).float().mul_(2.0 / 255.0).sub_(1.0)


def load_examples(role, data, device):
    """(target [N, 9, H, W], cond [N, C, H, W], weight [N, 1, H, W], normal [N, 3, H, W],
    tokens [N, 8]) from every shard, as `load_examples` in crates/train/src/train.rs."""
    prefix = "views-" if role == "estimator" else "uv-"
    files = sorted(glob.glob(os.path.join(data, prefix + "*.safetensors")))
    if not files:
        raise SystemExit(f"{data}: no {prefix}*.safetensors shards (run `matany dataset` first)")
    parts = {k: [] for k in ("target", "cond", "weight", "normal", "tokens")}
    for f in files:
        t = ct.read_safetensors(f)
        if role == "estimator":
            parts["target"].append(torch.cat([signed(t[k], device) for k in ("albedo", "rm", "bump")], 1))
            parts["cond"].append(torch.cat([signed(t[k], device) for k in ("image", "normal", "confidence")], 1))
            parts["weight"].append(torch.from_numpy(t["mask"].copy()).to(device).float() / 255.0 * 0.9 + 0.1)
            parts["normal"].append(signed(t["normal"], device))
            parts["tokens"].append(torch.from_numpy(t["tokens"].astype(np.int64)).to(device))
        else:
            parts["target"].append(torch.cat([signed(t[k], device) for k in ("truth_albedo", "truth_rm", "truth_bump")], 1))
            parts["cond"].append(torch.cat([signed(t[k], device) for k in ("ccm", "coarse_albedo", "coarse_rm", "coarse_bump")], 1))
            parts["weight"].append(torch.from_numpy(t["chart"].copy()).to(device).float() / 255.0 * 0.9 + 0.1)
            b, _, h, w = parts["target"][-1].shape
            parts["normal"].append(torch.zeros(b, 3, h, w, device=device))
            parts["tokens"].append(torch.zeros(b, ct.MAX_WORDS, dtype=torch.int64, device=device))
    return {k: torch.cat(v, 0) for k, v in parts.items()}


def weighted_mean(e, weight):
    return (e * weight).sum() / (weight.sum() * e.shape[1])


def shade(maps, normal, l):
    """`shade` in crates/train/src/train.rs: Lambert plus GGX D·V·F under light `l` (camera
    space, per sample [B, 3]) seen from +z, times n·l, times π."""
    unit = lambda t: t * 0.5 + 0.5  # noqa: E731
    albedo = unit(maps[:, 0:3])
    rough = unit(maps[:, 4:5]).clamp(0.05, 1.0)
    metal = unit(maps[:, 5:6]).clamp(0.0, 1.0)
    lt = l[:, :, None, None]
    h = l + torch.tensor([0.0, 0.0, 1.0], device=l.device)
    h = (h / h.norm(dim=1, keepdim=True))[:, :, None, None]
    n_dot_l = (normal * lt).sum(1, keepdim=True).clamp(0.0, 1.0)
    n_dot_h = (normal * h).sum(1, keepdim=True).clamp(0.0, 1.0)
    n_dot_v = normal[:, 2:3].clamp(1e-3, 1.0)
    a = rough * rough
    a2 = a * a
    d = a2 / ((n_dot_h * n_dot_h * (a2 - 1.0) + 1.0) ** 2 * math.pi)
    k = a / 2.0
    g1 = lambda x: x / (x * (1.0 - k) + k)  # noqa: E731
    nl = n_dot_l.clamp(1e-3, 1.0)
    vis = g1(nl) * g1(n_dot_v) / (nl * n_dot_v * 4.0)
    f0 = albedo * metal + (0.04 - 0.04 * metal)
    diffuse = albedo * (1.0 - metal) / math.pi
    return (diffuse + f0 * d * vis) * n_dot_l * math.pi


def random_lights(b, gen, device):
    """Directions from the upper hemisphere in front of the camera, as `random_light`."""
    u = torch.rand(b, 3, generator=gen, device=device)
    v = torch.stack([u[:, 0] * 1.6 - 0.8, u[:, 1] * 1.6 - 0.8, u[:, 2] * 0.6 + 0.4], 1)
    return v / v.norm(dim=1, keepdim=True)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["estimator", "refiner"])
    p.add_argument("--data", required=True)
    p.add_argument("-o", "--out", required=True)
    p.add_argument("--init", help="weights to start from (a matany model file); else a fresh initialization")
    p.add_argument("--steps", type=int, default=100000)
    p.add_argument("--minutes", type=float, default=1e9, help="stop after this many minutes of training")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--timesteps", choices=["all", "final"], default="all")
    p.add_argument("--render-weight", type=float, default=0.5)
    p.add_argument("--x0-weight", type=float, default=1.0)
    p.add_argument("--crop", type=int, default=0, help="random square crops of this size (the refiner's 64)")
    p.add_argument("--bf16", action="store_true", help="autocast the U-Net to bfloat16 (weights and AdamW stay f32)")
    p.add_argument("--save-every", type=int, default=1000)
    p.add_argument("--cosine", action="store_true", help="decay the learning rate to 0 along a cosine over --minutes (or --steps)")
    p.add_argument("--snapshots", type=int, default=0, help="split the run into this many parts in time and keep the model at the end of each but the last (model-1.safetensors …; the last is model.safetensors)")
    a = p.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    torch.manual_seed(a.seed)
    gen = torch.Generator(device=device).manual_seed(a.seed)
    os.makedirs(a.out, exist_ok=True)
    t0 = time.time()
    data = load_examples(a.role, a.data, device)
    n = data["target"].shape[0]
    print(f"{n} examples of {tuple(data['target'].shape[1:])} from {a.data} in {time.time() - t0:.1f} s on {device}", flush=True)
    if a.init:
        model = ct.load(a.role, a.init, device)
    else:
        model = ct.CompactModel(a.role, ct.VOCABULARY).to(device)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=a.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    abar = torch.tensor(ct.alphas_cumprod(), dtype=torch.float64, device=device)
    log = open(os.path.join(a.out, "loss.csv"), "w")
    log.write("step,loss,v,x0,render,grad_norm,seconds\n")
    start = time.time()
    step = 0
    snapped = 0
    while step < a.steps and time.time() - start < a.minutes * 60:
        ts = time.time()
        idx = torch.randint(0, n, (a.batch,), generator=gen, device=device)
        x0, cond, weight, normal = (data[k][idx] for k in ("target", "cond", "weight", "normal"))
        tokens = data["tokens"][idx]
        if a.crop and a.crop < x0.shape[2]:
            # Each sample at its own offset, as `random_crops`.
            ys = torch.randint(0, x0.shape[2] - a.crop + 1, (a.batch,), generator=gen, device=device).tolist()
            xs = torch.randint(0, x0.shape[3] - a.crop + 1, (a.batch,), generator=gen, device=device).tolist()
            crop = lambda t: torch.stack([t[i, :, y:y + a.crop, x:x + a.crop] for i, (y, x) in enumerate(zip(ys, xs))])  # noqa: E731
            x0, cond, weight, normal = (crop(t) for t in (x0, cond, weight, normal))
        t = torch.full((a.batch,), 999, device=device) if a.timesteps == "final" else torch.randint(0, 1000, (a.batch,), generator=gen, device=device)
        noise = torch.randn(x0.shape, generator=gen, device=device)
        sa = abar[t].sqrt().float()[:, None, None, None]
        sb = (1.0 - abar[t]).sqrt().float()[:, None, None, None]
        xt = x0 * sa + noise * sb
        v_target = noise * sa - x0 * sb
        # Prompt dropout per sample (the Rust trainer drops a whole batch's in a fifth of steps).
        keep = (torch.rand(a.batch, generator=gen, device=device) >= 0.2)[:, None]
        tokens = tokens * keep
        with torch.autocast(device_type=device, dtype=torch.bfloat16, enabled=a.bf16):
            v = model(torch.cat([xt, cond], 1), t.float(), tokens)
        v = v.float()
        loss_v = weighted_mean((v - v_target) ** 2, weight)
        x0_pred = xt * sa - v * sb
        loss_x0 = weighted_mean((x0_pred - x0) ** 2, weight)
        loss = loss_v + a.x0_weight * loss_x0
        loss_r = torch.zeros((), device=device)
        if a.role == "estimator" and a.render_weight > 0:
            lights = random_lights(a.batch, gen, device)
            tm = lambda r: r / (r + 1.0)  # noqa: E731
            loss_r = weighted_mean((tm(shade(x0_pred, normal, lights)) - tm(shade(x0, normal, lights))).abs(), weight)
            loss = loss + a.render_weight * loss_r
        opt.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        if torch.isfinite(norm):
            # Linear warm-up, then (with --cosine) down to 0 at the end of the run's time or steps.
            done = max((time.time() - start) / (a.minutes * 60), step / a.steps)
            decay = 0.5 * (1.0 + math.cos(math.pi * min(done, 1.0))) if a.cosine else 1.0
            for g in opt.param_groups:
                g["lr"] = a.lr * min(1.0, (step + 1) / WARMUP_STEPS) * decay
            opt.step()
        step += 1
        if a.snapshots and snapped < a.snapshots - 1 and time.time() - start >= (snapped + 1) * a.minutes * 60 / a.snapshots:
            snapped += 1
            ct.save(model, os.path.join(a.out, f"model-{snapped}.safetensors"))
        if step % 50 == 0 or step == 1:
            log.write(f"{step},{loss.item():.6f},{loss_v.item():.6f},{loss_x0.item():.6f},{loss_r.item():.6f},{norm.item():.4f},{time.time() - ts:.4f}\n")
            log.flush()
            print(f"step {step}: loss {loss.item():.4f} (v {loss_v.item():.4f}, x0 {loss_x0.item():.4f}, render {loss_r.item():.4f}), "
                  f"{step * a.batch / (time.time() - start):.0f} samples/s", flush=True)
        if step % a.save_every == 0:
            ct.save(model, os.path.join(a.out, "model.safetensors"))
    ct.save(model, os.path.join(a.out, "model.safetensors"))
    took = time.time() - start
    print(f"{step} steps of {a.batch} ({step * a.batch} samples) in {took:.0f} s: {step * a.batch / took:.0f} samples/s; "
          f"wrote {os.path.join(a.out, 'model.safetensors')}", flush=True)


if __name__ == "__main__":
    main()
