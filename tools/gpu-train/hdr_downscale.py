"""Box-filters a Radiance .hdr environment to a smaller one (default 256 × 128), so that the
kit tools/gpu-train carries to an accelerator machine stays within what travels there.

    python3 tools/gpu-train/hdr_downscale.py IN.hdr OUT.hdr [WIDTH]
"""
import os
import sys

import numpy as np


def read_hdr(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"\n\n") + 2
    size_end = data.index(b"\n", end)
    parts = data[end:size_end].split()
    if parts[0] != b"-Y" or parts[2] != b"+X":
        raise SystemExit(f"{path}: only -Y H +X X orientation is read")
    h, w = int(parts[1]), int(parts[3])
    buf = np.frombuffer(data, dtype=np.uint8, offset=size_end + 1)
    rgbe = np.zeros((h, w, 4), dtype=np.uint8)
    at = 0
    for y in range(h):
        if buf[at] == 2 and buf[at + 1] == 2 and (int(buf[at + 2]) << 8 | buf[at + 3]) == w:
            at += 4
            for c in range(4):
                x = 0
                while x < w:
                    n = int(buf[at])
                    at += 1
                    if n > 128:
                        rgbe[y, x:x + n - 128, c] = buf[at]
                        at += 1
                        x += n - 128
                    else:
                        rgbe[y, x:x + n, c] = buf[at:at + n]
                        at += n
                        x += n
        else:
            rgbe[y] = buf[at:at + 4 * w].reshape(w, 4)
            at += 4 * w
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(1.0, e - 136), 0.0)
    return rgbe[..., :3].astype(np.float64) * scale[..., None]


def write_hdr(path, rgb):
    h, w, _ = rgb.shape
    m = rgb.max(axis=2)
    mant, exp = np.frexp(m)
    scale = np.where(m > 1e-32, mant * 256.0 / np.maximum(m, 1e-32), 0.0)
    rgbe = np.zeros((h, w, 4), dtype=np.uint8)
    rgbe[..., :3] = np.clip(rgb * scale[..., None], 0, 255).astype(np.uint8)
    rgbe[..., 3] = np.where(m > 1e-32, exp + 128, 0).astype(np.uint8)
    tmp = path + ".partial"
    with open(tmp, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {h} +X {w}\n".encode())
        f.write(rgbe.tobytes())  # flat scanlines: valid wherever a line does not start 2, 2
    os.replace(tmp, path)


def main():
    src, dst = sys.argv[1], sys.argv[2]
    width = int(sys.argv[3]) if len(sys.argv) > 3 else 256
    img = read_hdr(src)
    k = img.shape[1] // width
    h, w = img.shape[0] // k, img.shape[1] // k
    small = img[: h * k, : w * k].reshape(h, k, w, k, 3).mean(axis=(1, 3))
    write_hdr(dst, small)


if __name__ == "__main__":
    main()
