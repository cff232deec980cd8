"""A lit, vertex-coloured scan for timing `matany paint` on meshes without textures.

A bumpy sphere of N x N vertices (2 N (N - 1) triangles), two-colour stripes along the
azimuth lit by 0.25 + 0.75 max(0, n.l), stored as 8-bit sRGB vertex colours in a binary PLY
as phone and photogrammetry scanners export them (no UVs, no normals).

    python3 bench/vertex_scan_sphere.py 1000 /tmp/scan-1m.ply
    matany paint /tmp/scan-1m.ply -o /tmp/scan-1m   # report.json: seconds per stage
"""
import sys

import numpy as np

n, out = int(sys.argv[1]), sys.argv[2]
theta = np.linspace(0.001, np.pi - 0.001, n)
phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
T, P = np.meshgrid(theta, phi, indexing="ij")
r = 0.5 + 0.03 * np.sin(8 * T) * np.cos(6 * P)
V = np.stack([r * np.sin(T) * np.cos(P), r * np.cos(T), r * np.sin(T) * np.sin(P)], -1).reshape(-1, 3).astype(np.float32)
N = V / np.linalg.norm(V, axis=1, keepdims=True)
light = np.array([0.4, 0.8, 0.45])
light /= np.linalg.norm(light)
shade = 0.25 + 0.75 * np.maximum(N @ light, 0)
albedo = np.where(((P.reshape(-1) * 8 / np.pi).astype(int) % 2)[:, None] == 0, [0.7, 0.5, 0.3], [0.5, 0.6, 0.7])
lit = albedo * shade[:, None]
srgb = np.where(lit <= 0.0031308, 12.92 * lit, 1.055 * lit ** (1 / 2.4) - 0.055)
colours = (srgb * 255).round().astype(np.uint8)
idx = np.arange(n * n).reshape(n, n)
a, b = idx[:-1, :], idx[1:, :]
c, d = np.roll(idx, -1, 1)[1:, :], np.roll(idx, -1, 1)[:-1, :]
F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
with open(out, "wb") as f:
    f.write(
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"property uchar red\nproperty uchar green\nproperty uchar blue\nelement face {len(F)}\n"
        "property list uchar int vertex_indices\nend_header\n".encode()
    )
    vertices = np.zeros(len(V), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    vertices["p"], vertices["c"] = V, colours
    f.write(vertices.tobytes())
    faces = np.zeros(len(F), dtype=[("n", "u1"), ("i", "<i4", 3)])
    faces["n"], faces["i"] = 3, F
    f.write(faces.tobytes())
print(f"{out}: {len(V)} vertices, {len(F)} triangles")
