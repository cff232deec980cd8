"""Does a real asset's albedo say where its metal and its rough parts are? A probe for the
prior that `paint` gives textured inputs (docs/models.md → On real assets).

Renders every training and validation asset unlit from the 10 reference views with
`matany render` (albedo and roughness-metallic passes, 128²), then fits a gradient-boosted
per-pixel regressor of metallic and of roughness on the albedo: its sRGB colour, luminance,
saturation, and mean / spread of luminance and mean colour over 5- and 15-pixel windows,
plus the view's mean colour. Scores, as RMSE over covered pixels, leave-one-asset-out over
the training assets and, trained on all of them, on the validation assets, beside the
constants (metallic 0, roughness 0.5). The mean per asset, as `matany eval --paint` reports.

    pip install scikit-learn scipy pillow numpy
    python3 bench/albedo_probe.py [MATANY_BINARY] [WORK_DIR]

Run from the repository root with ../shared beside it.
"""
import os
import subprocess
import sys

import numpy as np
from PIL import Image
from scipy.ndimage import uniform_filter
from sklearn.ensemble import HistGradientBoostingRegressor

BINARY = sys.argv[1] if len(sys.argv) > 1 else "target/release/matany"
WORK = sys.argv[2] if len(sys.argv) > 2 else "/tmp/albedo-probe"
PER_ASSET = 4000  # training pixels drawn per asset, so that large assets do not dominate


def asset_list(path):
    with open(path) as f:
        return [line.strip() for line in f if line.strip() and not line.startswith("#")]


def render(asset):
    out = os.path.join(WORK, os.path.basename(os.path.dirname(asset)))
    if not os.path.exists(os.path.join(out, "09_rm.png")):
        subprocess.run([BINARY, "render", asset, "--passes", "albedo,rm", "--size", "128", "-o", out], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out


def features(folder):
    xs, metal, rough = [], [], []
    for v in range(10):
        a = np.asarray(Image.open(f"{folder}/{v:02d}_albedo.png").convert("RGB"), dtype=np.float32) / 255
        rm = np.asarray(Image.open(f"{folder}/{v:02d}_rm.png"), dtype=np.float32) / 255
        covered = rm[..., 3] > 0.5
        lum = a.mean(2)
        hi, lo = a.max(2), a.min(2)
        f = [a[..., 0], a[..., 1], a[..., 2], lum, (hi - lo) / (hi + 1e-3)]
        for k in (5, 15):
            mu = uniform_filter(lum, k)
            f += [mu, np.sqrt(np.maximum(uniform_filter(lum * lum, k) - mu * mu, 0))]
            f += [uniform_filter(a[..., c], k) for c in range(3)]
        view_mean = np.broadcast_to(a[covered].mean(0), a.shape)
        x = np.concatenate([np.stack(f, -1), view_mean], -1)
        xs.append(x[covered])
        rough.append(rm[..., 1][covered])
        metal.append(rm[..., 2][covered])
    return np.concatenate(xs), {"metallic": np.concatenate(metal), "roughness": np.concatenate(rough)}


def fit(data, names, target):
    rng = np.random.default_rng(0)
    xs, ys = [], []
    for n in names:
        x, y = data[n]
        pick = rng.choice(len(x), min(len(x), PER_ASSET), replace=False)
        xs.append(x[pick])
        ys.append(y[target][pick])
    model = HistGradientBoostingRegressor(max_iter=150, learning_rate=0.05, max_leaf_nodes=15, min_samples_leaf=200, random_state=0)
    return model.fit(np.concatenate(xs), np.concatenate(ys))


def rmse(p, y):
    return float(np.sqrt(np.mean((p - y) ** 2)))


def main():
    os.makedirs(WORK, exist_ok=True)
    train = asset_list("bench/training-assets.txt")
    val = asset_list("bench/validation-assets.txt")
    data = {a: features(render(a)) for a in train + val}
    print("| target | assets | probe | constant | probe better on |\n|---|---|---:|---:|---:|")
    for target, constant in (("metallic", 0.0), ("roughness", 0.5)):
        loo = []
        for held in train:
            model = fit(data, [a for a in train if a != held], target)
            x, y = data[held]
            loo.append((rmse(np.clip(model.predict(x), 0, 1), y[target]), rmse(np.full_like(y[target], constant), y[target])))
        model = fit(data, train, target)
        held_out = []
        for a in val:
            x, y = data[a]
            held_out.append((rmse(np.clip(model.predict(x), 0, 1), y[target]), rmse(np.full_like(y[target], constant), y[target])))
        for label, rows in (("training, leave-one-out", loo), ("validation", held_out)):
            probe, const = np.mean([r[0] for r in rows]), np.mean([r[1] for r in rows])
            wins = sum(r[0] < r[1] for r in rows)
            print(f"| {target} | {label} | {probe:.4f} | {const:.4f} | {wins}/{len(rows)} |")


if __name__ == "__main__":
    main()
