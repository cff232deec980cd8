#!/usr/bin/env bash
# Makes .gpu-kit/, what a training run on an accelerator machine needs beside the repository
# (docs/models.md → Training on an accelerator): a `matany` built without its compiled-in
# models (28 MB less), the real training assets re-baked into 256² atlases as GLB, and the
# HDR environments box-filtered to 256 × 128 — within the 64 MiB that travels with the
# repository. Run from the repository root with ../shared beside it.
set -euo pipefail
kit=.gpu-kit
rm -rf "$kit" && mkdir -p "$kit/assets" "$kit/env"
cargo build --release -p matany --no-default-features
strip -o "$kit/matany" target/release/matany
# xz, since Python's standard library unpacks it wherever the kit lands.
xz -9 -T0 "$kit/matany"
# The training assets, less the six held out for fitting the shrinkage (docs/models.md).
hold="barrel_03|MaterialsVariantsShoe|Television_01|security_light|round_wooden_table_01|TennisRacquet"
for asset in $(grep -v -E "$hold" bench/training-assets.txt); do
  name=$(basename "$(dirname "$asset")")
  target/release/matany convert "$asset" "$kit/assets/$name.glb" --unwrap always --texture-size 256 --no-occlusion >/dev/null 2>"$kit/convert.log" \
    || { cat "$kit/convert.log"; echo "pack.sh: could not convert $asset" >&2; exit 1; }
done
for env in ../shared/assets/hdri-train/*.hdr ../shared/assets/hdri-studio_small_05_1k/*.hdr ../shared/assets/hdri-noon_grass_1k/*.hdr; do
  python3 tools/gpu-train/hdr_downscale.py "$env" "$kit/env/$(basename "$env")"
done
# Back to the usual build (cargo keeps both, so this only relinks).
cargo build --release -p matany
rm -f "$kit/convert.log"
tar -C "$kit" -cf - assets env | xz -9 -T0 > "$kit/data.tar.xz"
rm -rf "$kit/assets" "$kit/env"
# The U-Net's blocks are diffusers'; the accelerator machine has PyTorch but not diffusers.
python3 -m pip download -q --no-deps --only-binary=:all: -d "$kit/wheels" diffusers==0.28.2 huggingface_hub==0.25.2
du -sh "$kit" "$kit"/*
