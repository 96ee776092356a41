#!/usr/bin/env bash
# Regenerates the golden fixtures in tests/fixtures/golden/ (see README.md there).
# Needs: cargo, python3 with torch, torchvision, safetensors, numpy, pillow.
#   export/reference/make_golden.sh            # seed 1
#   SEED=3 export/reference/make_golden.sh
set -euo pipefail
SEED="${SEED:-1}"
ROOT="$(git -C "$(dirname "$0")" rev-parse --show-toplevel)"
cd "$ROOT"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT

# 1. the exporter's seeded weights, as safetensors (encoder.<key> / decoder.<key>)
cargo run --quiet -- export --seed "$SEED" --out "$WORK/model" --save-weights "$WORK/seed$SEED.safetensors"

# 2. the inputs (deterministic; committed, regenerated here only if missing)
[ -f tests/fixtures/inputs.json ] || python3 export/reference/make_inputs.py --out tests/fixtures

# 3. the independent PyTorch reference on those weights
python3 export/reference/make_golden.py \
    --weights "$WORK/seed$SEED.safetensors" --seed "$SEED" \
    --inputs tests/fixtures/inputs.json --out tests/fixtures/golden --iters 1 2 3 \
    --command "SEED=$SEED export/reference/make_golden.sh"
