"""The compact models of `matany` in PyTorch, with candle's key names, for training where an
accelerator is at hand (docs/models.md → Training on an accelerator).

The U-Net is the benchmark peer's (`bench/runtime_peer.py`: diffusers' blocks around the
triple-head routing); this file adds the word encoder, the configs of `crates/models/src/
compact/mod.rs`, the noise schedule, and safetensors in and out (f16 model files, as
`matany train` writes them; loading checks every name and shape both ways).
"""
import json
import os
import struct
import sys

import numpy as np
import torch
from torch import nn

# diffusers 0.28 imports transformers, accelerate and peft whenever they are installed. On the
# accelerator machine those are versions made for a newer huggingface_hub than the one the kit
# carries for diffusers, and its U-Net blocks need none of them: hidden, diffusers takes them
# for absent.
for _name in ("transformers", "accelerate", "peft"):
    sys.modules.setdefault(_name, None)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "bench"))
from runtime_peer import TripleHeadUNet  # noqa: E402

CONTEXT_DIM = 64
MAX_WORDS = 8
# Words of `Vocabulary::default()` (crates/models/src/compact/vocab.rs), padding included.
VOCABULARY = 66


def unet_config(role):
    """crates/models/src/compact/mod.rs, `unet_config`."""
    return {
        "in_channels": 10 if role == "estimator" else 9,
        "out_channels": 3,
        "block_out_channels": [32, 64, 96, 128],
        "layers_per_block": 1,
        "attention_head_dim": [1, 2, 4, 4],
        "cross_attention_dim": CONTEXT_DIM,
        "use_linear_projection": True,
        "down_block_types": ["DownBlock2D", "DownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"],
        "up_block_types": ["UpBlock2D", "CrossAttnUpBlock2D", "UpBlock2D", "UpBlock2D"],
    }


def alphas_cumprod():
    """DDPM's linear β from 1e-4 to 0.02 over 1,000 steps (`scheduler_config`), in float64
    as the Rust side computes it."""
    betas = np.linspace(0.0001, 0.02, 1000, dtype=np.float64)
    return np.cumprod(1.0 - betas)


class WordEncoder(nn.Module):
    """Word and position embeddings, then a layer norm: ids [B, 8] → context [B, 8, 64]."""

    def __init__(self, vocab):
        super().__init__()
        self.words = nn.Embedding(vocab, CONTEXT_DIM)
        self.positions = nn.Embedding(MAX_WORDS, CONTEXT_DIM)
        self.norm = nn.LayerNorm(CONTEXT_DIM, eps=1e-5)

    def forward(self, ids):
        pos = torch.arange(MAX_WORDS, device=ids.device)
        return self.norm(self.words(ids) + self.positions(pos)[None])


class CompactModel(nn.Module):
    def __init__(self, role, vocab):
        super().__init__()
        self.role = role
        self.unet = TripleHeadUNet(unet_config(role))
        self.text = WordEncoder(vocab)

    def forward(self, sample, t, ids):
        return self.unet(sample, t, self.text(ids))


# safetensors without the package: an 8-byte header length, a JSON header, raw little-endian
# data. The device machine has the package, but this keeps the kit to PyTorch alone.
DTYPES = {"F32": np.float32, "F16": np.float16, "U8": np.uint8, "U32": np.uint32, "I64": np.int64}


def read_safetensors(path):
    with open(path, "rb") as f:
        n = struct.unpack("<Q", f.read(8))[0]
        header = json.loads(f.read(n))
        data = f.read()
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        lo, hi = meta["data_offsets"]
        array = np.frombuffer(data[lo:hi], dtype=DTYPES[meta["dtype"]]).reshape(meta["shape"])
        out[name] = array
    return out


def write_safetensors(path, tensors):
    """`tensors`: name → numpy array (float16, float32, uint8 or uint32). Written to a
    temporary name first, then renamed."""
    names = {np.dtype(t): name for name, t in DTYPES.items()}
    header, blobs, at = {}, [], 0
    for name in sorted(tensors):
        a = np.ascontiguousarray(tensors[name])
        b = a.tobytes()
        header[name] = {"dtype": names[a.dtype], "shape": list(a.shape), "data_offsets": [at, at + len(b)]}
        blobs.append(b)
        at += len(b)
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    tmp = path + ".partial"
    with open(tmp, "wb") as f:
        f.write(struct.pack("<Q", len(h)))
        f.write(h)
        for b in blobs:
            f.write(b)
    os.replace(tmp, path)


def load(role, path, device="cpu"):
    """A model from a `matany` model or checkpoint file; every tensor of the model must be
    there with its shape (the optimizer moments of a checkpoint are ignored)."""
    t = read_safetensors(path)
    vocab = t["text.words.weight"].shape[0]
    model = CompactModel(role, vocab)
    own = model.state_dict()
    missing = [k for k in own if k not in t]
    unexpected = [k for k in t if k not in own and not k.startswith("adam.")]
    wrong = [k for k in own if k in t and tuple(t[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or wrong:
        raise ValueError(f"{path}: not a compact {role}: missing {missing[:5]}, unexpected {unexpected[:5]}, mis-shaped {wrong[:5]}")
    model.load_state_dict({k: torch.from_numpy(np.array(t[k], dtype=np.float32)) for k in own})
    return model.to(device)


def save(model, path):
    """The model file as `matany train` writes it: every variable in f16."""
    write_safetensors(path, {k: v.detach().float().cpu().numpy().astype(np.float16) for k, v in model.state_dict().items()})
