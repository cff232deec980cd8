#!/usr/bin/env bash
# Runs on the accelerator machine, from the repository root, with .gpu-kit carried
# (tools/gpu-train/pack.sh made it): makes the training data with the carried `matany`
# (the README's real-asset recipe, more of it), trains the estimator in PyTorch for
# $MINUTES minutes (learning rate down a cosine), and leaves the model with two earlier
# snapshots (model-1 and model-2, a third and two thirds of the way), its loss log and the
# run's log in $OUT.
#   device run: tools/gpu-train/device.sh   (carry: .gpu-kit; MINUTES, BATCH, OBJECTS to change)
set -euo pipefail
MINUTES=${MINUTES:-6}
BATCH=${BATCH:-128}
OBJECTS=${OBJECTS:-2000}
REPEATS=${REPEATS:-40}
OUT=${OUT:-/tmp/gpu-out}
mkdir -p "$OUT" /tmp/kit
exec > >(tee "$OUT/log.txt") 2>&1
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .gpu-kit/wheels/*.whl
export PYTHONPATH=/tmp/site
# Fail in a second, not after the data: the model must build and run with the carried wheels.
python3 -c "import sys, torch; sys.path.insert(0, 'tools/gpu-train'); import compact_torch as ct
m = ct.CompactModel('estimator', ct.VOCABULARY); print('model builds:', sum(p.numel() for p in m.parameters()), 'parameters; torch', torch.__version__)
print(m(torch.zeros(1, 16, 32, 32), torch.tensor([999.0]), torch.zeros(1, 8, dtype=torch.long)).shape)"
python3 -c "import lzma, shutil, tarfile
with lzma.open('.gpu-kit/matany.xz') as f, open('/tmp/kit/matany', 'wb') as g: shutil.copyfileobj(f, g)
tarfile.open('.gpu-kit/data.tar.xz').extractall('/tmp/kit')"
chmod +x /tmp/kit/matany
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
ASSETS=$(ls /tmp/kit/assets/*.glb | sed 's/^/--asset /')
ENVS=$(ls /tmp/kit/env/*.hdr | sed 's/^/--env /')
t0=$(date +%s)
# shellcheck disable=SC2086
/tmp/kit/matany dataset -o /tmp/data --objects "$OBJECTS" --seed 31 --asset-repeats "$REPEATS" $ASSETS $ENVS \
  --mix light-less=0.5,de-lit=0.2,realistic=0.15,unrealistic=0.1,texture-less=0.05 --albedo-jitter 0.04 | tail -3
echo "dataset: $(( $(date +%s) - t0 )) s, $(du -sh /tmp/data | cut -f1)"
# A command there runs at most 600 s: whatever the data took comes off the training time.
MINUTES=$(python3 -c "print(min($MINUTES, (${BUDGET:-560} - $SECONDS - 45) / 60))")
if python3 -c "import sys; sys.exit(0 if $MINUTES >= 0.5 else 1)"; then
  echo "training for $MINUTES minutes"
else
  echo "no time left to train after the data ($SECONDS s): lower OBJECTS or REPEATS"; exit 1
fi
python3 tools/gpu-train/train.py estimator --data /tmp/data -o "$OUT" --init models/compact/estimator.safetensors \
  --timesteps final --minutes "$MINUTES" --batch "$BATCH" --lr "${LR:-5e-4}" --cosine --snapshots 3 --seed 21 --bf16 --save-every 500
ls -la "$OUT"
