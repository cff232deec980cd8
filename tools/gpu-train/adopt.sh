#!/usr/bin/env bash
# After a run of device.sh: checks the returned estimator against candle, makes a model
# folder of it (the shipped refiner and prompt estimator beside it), fits its shrinkage on
# the six training assets the run held out, and measures the validation assets with it —
# docs/models.md → Training on an accelerator. Run from the repository root with ../shared
# beside it:   tools/gpu-train/adopt.sh RETURNED/model.safetensors runs/gpu1
# (and likewise for the snapshots model-1, model-2, each into its own folder, to see which
# point of the run generalizes best: the held-out fit says, not the loss).
set -euo pipefail
model=$1
dir=$2
mkdir -p "$dir"
cargo build --release -p matany
cargo build --release -p matany-models --example compact_forward
python3 tools/gpu-train/parity.py estimator "$model"
cp "$model" "$dir/estimator.safetensors"
cp models/compact/refiner.safetensors models/compact/estimator-prompt.safetensors "$dir/"
hold="barrel_03|MaterialsVariantsShoe|Television_01|security_light|round_wooden_table_01|TennisRacquet"
# The raw estimates on the held-out training assets give the least-squares shrinkage …
# shellcheck disable=SC2046
target/release/matany eval --paint $(grep -E "$hold" bench/training-assets.txt) --model "$dir" --raw \
  --fit-shrinkage "$dir/shrinkage.json" --json "$dir/held-out.json" | tail -8
# … and the validation assets are measured with it, beside the constants.
# shellcheck disable=SC2046
target/release/matany eval --paint $(cat bench/validation-assets.txt) --model "$dir" \
  --variants albedo-only,scan --json "$dir/validation.json" | tail -8
