"""Peer for the neural-runtime benchmark (`cargo bench -p matany-models --bench runtime`): the
same networks in PyTorch + diffusers, random weights, the same thread count and shapes as the
Rust side, timed best of N after a warm-up. Also counts each job's floating-point operations
with torch's FlopCounterMode (attention through the math backend so that its matrix products
are counted too), which the Rust side uses for the fraction of peak.
Optional dependency:
    pip install torch==2.4.1 diffusers==0.28.2
Usage: python3 runtime_peer.py THREADS JOBS_JSON; JOBS_JSON holds a list of
{"kind": "unet" | "train" | "vae", "config": {...}, "size": N, "batch": B, "reps": R};
prints one line per job, prefixed "MATANY_PEER ".
"""
import json
import sys
import time

import torch
from diffusers.models.embeddings import TimestepEmbedding, Timesteps
from diffusers.models.unets.unet_2d_blocks import UNetMidBlock2DCrossAttn, get_down_block, get_up_block
from torch import nn


class TripleHeadUNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        ch = c["block_out_channels"]
        n = len(ch)
        heads = c["attention_head_dim"]
        heads = heads if isinstance(heads, list) else [heads] * n
        temb = ch[0] * 4
        hc = c["out_channels"]
        common = dict(num_layers=c["layers_per_block"], temb_channels=temb, resnet_eps=1e-5, resnet_act_fn="silu",
                      resnet_groups=32, cross_attention_dim=c["cross_attention_dim"], downsample_padding=1,
                      use_linear_projection=c["use_linear_projection"], upcast_attention=True)
        self.hc = hc
        self.refiner = c["in_channels"] == 3 * hc
        self.conv_in = nn.ModuleList([nn.Conv2d(c["in_channels"], ch[0], 3, padding=1) for _ in range(3)])
        self.time_proj = Timesteps(ch[0], True, 0)
        self.time_embedding = TimestepEmbedding(ch[0], temb)

        def down(i, in_c, out_c):
            return get_down_block(c["down_block_types"][i], in_channels=in_c, out_channels=out_c, add_downsample=i < n - 1,
                                  num_attention_heads=heads[i], attention_head_dim=heads[i], **common)

        self.down_blocks_outer = nn.ModuleList([down(0, ch[0], ch[0]) for _ in range(3)])
        self.conv_down = nn.Conv2d(3 * ch[0], ch[0], 3, padding=1)
        self.conv_down_res = nn.Conv2d(3 * ch[0], ch[0], 3, padding=1)
        self.down_blocks = nn.ModuleList([down(i, ch[i - 1], ch[i]) for i in range(1, n)])
        self.mid_block = UNetMidBlock2DCrossAttn(in_channels=ch[-1], temb_channels=temb, resnet_eps=1e-5, resnet_groups=32,
                                                 cross_attention_dim=c["cross_attention_dim"], num_attention_heads=heads[-1],
                                                 use_linear_projection=c["use_linear_projection"], upcast_attention=True)
        rev = list(reversed(ch))
        rheads = list(reversed(heads))

        def up(i):
            prev = rev[0] if i == 0 else rev[i - 1]
            inp = rev[min(i + 1, n - 1)]
            return get_up_block(c["up_block_types"][i], num_layers=c["layers_per_block"] + 1, in_channels=inp,
                                out_channels=rev[i], prev_output_channel=prev, temb_channels=temb, add_upsample=i < n - 1,
                                resnet_eps=1e-5, resnet_act_fn="silu", resnet_groups=32, resolution_idx=i,
                                cross_attention_dim=c["cross_attention_dim"], num_attention_heads=rheads[i],
                                attention_head_dim=rheads[i], use_linear_projection=c["use_linear_projection"], upcast_attention=True)

        self.up_blocks = nn.ModuleList([up(i) for i in range(n - 1)])
        self.up_blocks_outer = nn.ModuleList([up(n - 1) for _ in range(3)])
        self.conv_norm_out = nn.ModuleList([nn.GroupNorm(32, ch[0], eps=1e-5) for _ in range(3)])
        self.conv_act = nn.SiLU()
        self.conv_out = nn.ModuleList([nn.Conv2d(ch[0], hc, 3, padding=1) for _ in range(3)])

    def forward(self, sample, t, ehs):
        hc = self.hc
        temb = self.time_embedding(self.time_proj(t).to(sample.dtype))
        stack, downs = [], []
        for i in range(3):
            noisy = sample[:, hc * i:hc * (i + 1)]
            if self.refiner:
                x = torch.cat([noisy, sample[:, 4 * hc + hc * i:5 * hc + hc * i], sample[:, 3 * hc:4 * hc]], 1)
            else:
                x = torch.cat([noisy, sample[:, 3 * hc:]], 1)
            h = self.conv_in[i](x)
            d, res = self.down_blocks_outer[i](h, temb, encoder_hidden_states=ehs)
            stack += [h] + list(res[:-1])
            downs.append(d)
        fused = torch.cat(downs, 1)
        x = self.conv_down(fused)
        stack.append(self.conv_down_res(fused))
        for b in self.down_blocks:
            if getattr(b, "has_cross_attention", False):
                x, res = b(x, temb, encoder_hidden_states=ehs)
            else:
                x, res = b(x, temb)
            stack += list(res)
        x = self.mid_block(x, temb, encoder_hidden_states=ehs)
        for b in self.up_blocks:
            k = len(b.resnets)
            skips, stack = tuple(stack[-k:]), stack[:-k]
            if getattr(b, "has_cross_attention", False):
                x = b(x, skips, temb, encoder_hidden_states=ehs)
            else:
                x = b(x, skips, temb)
        k = len(self.up_blocks_outer[0].resnets)
        outs = []
        for i in range(3):
            y = self.up_blocks_outer[i](x, tuple(stack[k * i:k * (i + 1)]), temb, encoder_hidden_states=ehs)
            outs.append(self.conv_out[i](self.conv_act(self.conv_norm_out[i](y))))
        return torch.cat(outs, 1)


def unet_inputs(cfg, size, batch):
    hc = cfg["out_channels"]
    cin = 7 * hc if cfg["in_channels"] == 3 * hc else 3 * hc + (cfg["in_channels"] - hc)
    x = torch.randn(batch, cin, size, size)
    t = torch.full((batch,), 981.0)
    ehs = torch.randn(batch, 77, cfg["cross_attention_dim"])
    return x, t, ehs


def build(job):
    """(module, step function) for one job; the step runs what is timed."""
    cfg, size, batch = job["config"], job["size"], job["batch"]
    if job["kind"] == "vae":
        from diffusers import AutoencoderKL
        n = len(cfg["block_out_channels"])
        vae = AutoencoderKL(in_channels=cfg.get("in_channels", 3), out_channels=cfg.get("out_channels", 3),
                            down_block_types=("DownEncoderBlock2D",) * n, up_block_types=("UpDecoderBlock2D",) * n,
                            block_out_channels=tuple(cfg["block_out_channels"]), layers_per_block=cfg.get("layers_per_block", 1),
                            latent_channels=cfg.get("latent_channels", 4), norm_num_groups=cfg.get("norm_num_groups", 32)).eval()
        z = torch.randn(batch, cfg.get("latent_channels", 4), size, size)

        def step():
            with torch.inference_mode():
                return vae.decode(z).sample
        return vae, step
    model = TripleHeadUNet(cfg)
    x, t, ehs = unet_inputs(cfg, size, batch)
    if job["kind"] == "unet":
        model.eval()

        def step():
            with torch.inference_mode():
                return model(x, t, ehs)
        return model, step
    model.train()
    target = torch.randn(batch, 3 * cfg["out_channels"], size, size)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)

    def step():
        opt.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(model(x, t, ehs), target)
        loss.backward()
        opt.step()
        return loss
    return model, step


def count_flops(job):
    """Floating-point operations of one step (multiply-add = 2), attention included."""
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode
    model, step = build(job)
    # Outside inference_mode (which hides operations from the counter).
    counter = FlopCounterMode(display=False)
    with sdpa_kernel(SDPBackend.MATH), counter:
        if job["kind"] == "train":
            step()
        else:
            with torch.no_grad():
                forward(model, job)
    return counter.get_total_flops()


def forward(model, job):
    cfg, size, batch = job["config"], job["size"], job["batch"]
    if job["kind"] == "vae":
        model.decode(torch.randn(batch, cfg.get("latent_channels", 4), size, size))
    else:
        model(*unet_inputs(cfg, size, batch))


def main():
    threads, jobs_path = int(sys.argv[1]), sys.argv[2]
    torch.set_num_threads(threads)
    with open(jobs_path) as f:
        jobs = json.load(f)
    for i, job in enumerate(jobs):
        model, step = build(job)
        params = sum(p.numel() for p in model.parameters())
        step()  # warm-up
        best = float("inf")
        for _ in range(job.get("reps", 2)):
            t0 = time.perf_counter()
            step()
            best = min(best, time.perf_counter() - t0)
        del model, step
        flops = count_flops(job)
        print("MATANY_PEER " + json.dumps({"job": i, "seconds": best, "params": params, "flops": flops, "torch": torch.__version__}), flush=True)


if __name__ == "__main__":
    main()
