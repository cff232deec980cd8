#!/usr/bin/env bash
# Checks that two revisions write the same bytes for the README's commands: a restructuring
# (moving code between crates and files) must not change a single output byte.
#
#   tools/same-outputs.sh BEFORE [AFTER]     # revisions; AFTER defaults to the working tree
#
# Both are built in release mode into one target directory (dependencies compile once) and
# run the same commands: the README's quickstart (the generated barrel painted with its
# prompt), `convert` and `info`, and, when ../shared is beside the checkout, a real textured
# asset painted as albedo-only and as a scan. Every output file is compared byte for byte
# except report.json, which is compared without its timings and peak memory (they are measured,
# not computed).
# Exit 0 when all match, 1 with the files that differ.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
before=${1:?usage: tools/same-outputs.sh BEFORE [AFTER]}
after=${2:-}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$root/target}
# The revisions' sources sit at fixed paths under the target directory, so that a second run
# finds their crates built (cargo keys a crate's build by its path).
work=$CARGO_TARGET_DIR/same-outputs
rm -rf "$work/out-before" "$work/out-after"
mkdir -p "$work"
trap 'git -C "$root" worktree remove --force "$work/src-before" >/dev/null 2>&1 || true; git -C "$root" worktree remove --force "$work/src-after" >/dev/null 2>&1 || true' EXIT

build() { # revision ("" = the working tree) → binary at $work/matany-$2
  local rev=$1 name=$2 src=$root
  if [ -n "$rev" ]; then
    src=$work/src-$name
    git -C "$root" worktree remove --force "$src" >/dev/null 2>&1 || rm -rf "$src"
    git -C "$root" worktree prune
    git -C "$root" worktree add --detach -q "$src" "$rev"
  fi
  (cd "$src" && cargo build -q --release -p matany)
  cp "$CARGO_TARGET_DIR/release/matany" "$work/matany-$name"
}

run_all() { # binary, output folder
  local bin=$1 out=$2
  mkdir -p "$out" && cd "$out"
  "$bin" example barrel barrel.obj >/dev/null
  "$bin" paint barrel.obj --prompt "a wooden barrel with rusty iron bands" -o barrel/ 2>/dev/null
  "$bin" convert barrel/model.glb barrel.glb 2>/dev/null
  "$bin" info barrel.glb > info.txt
  local shared=$root/../shared/assets
  if [ -d "$shared/WaterBottle" ]; then
    "$bin" paint "$shared/WaterBottle/WaterBottle.gltf" --input-kind albedo --prompt "a painted metal water bottle with a plastic cap" -o bottle-albedo/ 2>/dev/null
    "$bin" paint "$shared/FlightHelmet/FlightHelmet.gltf" --input-kind scanned -o helmet-scan/ 2>/dev/null
  fi
  cd - >/dev/null
}

strip_timings() { # report.json without wall-clock fields
  python3 -c 'import json,sys
def drop(v):
    if isinstance(v, dict):
        return {k: drop(x) for k, x in v.items() if k not in ("timings", "elapsed", "seconds", "elapsed_s", "peak_memory_bytes")}
    if isinstance(v, list):
        return [drop(x) for x in v]
    return v
print(json.dumps(drop(json.load(open(sys.argv[1]))), sort_keys=True))' "$1"
}

build "$before" before
build "$after" after
run_all "$work/matany-before" "$work/out-before"
run_all "$work/matany-after" "$work/out-after"

differ=0 compared=0
while IFS= read -r f; do
  compared=$((compared + 1))
  a=$work/out-before/$f b=$work/out-after/$f
  if [ ! -f "$b" ]; then
    echo "only before: $f"; differ=1; continue
  fi
  if [ "$(basename "$f")" = report.json ]; then
    if [ "$(strip_timings "$a")" != "$(strip_timings "$b")" ]; then
      echo "differs: $f"
      diff <(strip_timings "$a" | python3 -m json.tool) <(strip_timings "$b" | python3 -m json.tool) | head -20 || true
      differ=1
    fi
  else
    cmp -s "$a" "$b" || { echo "differs: $f"; differ=1; }
  fi
done < <(cd "$work/out-before" && find . -type f | sort)
extra=$(comm -13 <(cd "$work/out-before" && find . -type f | sort) <(cd "$work/out-after" && find . -type f | sort))
[ -z "$extra" ] || { echo "only after: $extra"; differ=1; }
echo "$compared files compared between ${before} and ${after:-the working tree}"
exit $differ
