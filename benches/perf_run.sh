#!/usr/bin/env bash
# One measurement run: everything the results JSON holds,
# in one go on one machine, so that every ratio compares numbers taken minutes apart.
#
#   benches/perf_run.sh OUT.json [BEFORE_BIN]
#
# Needs: a release neat-rt (NEAT_RT, default target/release/neat-rt or
# $CARGO_TARGET_DIR/release/neat-rt), python3 with torch + onnxruntime + numpy,
# cyclictest (Debian rt-tests). BEFORE_BIN: an older neat-rt for the before/after rows.
# Writes the models and the torch-exported ONNX under $WORK (default /tmp/neat-perf).
# Nothing here asserts a time.
set -euo pipefail
out=${1:?usage: perf_run.sh OUT.json [BEFORE_BIN]}
before=${2:-}
root=$(cd "$(dirname "$0")/.." && pwd)
tgt=${CARGO_TARGET_DIR:-$root/target}
bin=${NEAT_RT:-$tgt/release/neat-rt}
work=${WORK:-/tmp/neat-perf}
frames=${FRAMES:-30}
periods=${PERIODS:-60000}
chunks=${JITTER_CHUNKS:-20}
mkdir -p "$work"
[ -x "$bin" ] || { echo "no neat-rt binary at $bin (cargo build --release)" >&2; exit 2; }

rm -rf "$work/fact" "$work/naive" "$work/direct" "$work/fact-before" "$work/naive-before"
# The product as deployed: every trunk form exported, then `neat-rt tune` picks the fastest
# per stage on this machine (fact/tuning.json; bench and the peers' neat-rt rows use it).
# TUNE=0 measures the export's own forms instead.
tune=${TUNE:-1}
if [ "$tune" = 1 ]; then
  "$bin" export --seed 1 --trunk-forms all --out "$work/fact" --save-weights "$work/seed1.safetensors" >/dev/null
  "$bin" tune --model "$work/fact" --frames "${TUNE_FRAMES:-10}" --max-threads 2 > "$work/tune.txt"
else
  "$bin" export --seed 1 --out "$work/fact" --save-weights "$work/seed1.safetensors" >/dev/null
fi
"$bin" export --seed 1 --field-form naive --out "$work/naive" >/dev/null
# The same network with every convolution direct (no Winograd), for the conv-form rows.
"$bin" export --seed 1 --conv-form direct --out "$work/direct" >/dev/null

# Before/after rows first (same load period as the peers below). The older
# build benches its own exports (its exporter and its runtime, as shipped).
if [ -n "$before" ]; then
  "$before" export --seed 1 --out "$work/fact-before" >/dev/null
  "$before" export --seed 1 --field-form naive --out "$work/naive-before" >/dev/null
  for t in 1 2; do
    echo "{\"threads\": $t, \"loadavg\": \"$(cut -d' ' -f1-3 /proc/loadavg)\", \"factored\": " > "$work/before-$t.json"
    "$before" bench --model "$work/fact-before" --frames "$frames" --threads $t --control-steps 0 --periods 0 --json >> "$work/before-$t.json"
    echo ", \"naive_field_before\": " >> "$work/before-$t.json"
    "$before" bench --model "$work/naive-before" --frames "$frames" --threads $t --control-steps 0 --periods 0 --json >> "$work/before-$t.json"
    echo "}" >> "$work/before-$t.json"
  done
fi

# Conv-form rows: Winograd (default export) against all-direct, interleaved frame by frame.
for t in 1 2; do
  "$bin" bench --model "$work/fact" --baseline-model "$work/direct" --frames "$frames" --threads $t \
    --control-steps 0 --periods 0 --json > "$work/conv-forms-$t.json"
done

python3 "$root/benches/peers.py" --weights "$work/seed1.safetensors" --frames "$frames" --threads 1 2 \
  --onnx-dir "$work/onnx" --neat-rt-bin "$bin" --neat-rt-model "$work/fact" \
  --neat-rt-naive-model "$work/naive" --cyclictest --periods "$periods" --jitter-chunks "$chunks" \
  --png "${out%.json}-wakeup.png" --json "$work/peers.json"

# The wake-up comparison again at the product's control period (neat.toml control.period_ms = 50):
# the same four alternating kinds, fewer periods (PRODUCT_PERIODS=0 skips it).
product_us=${PRODUCT_PERIOD_US:-50000}
product_periods=${PRODUCT_PERIODS:-1200}
product_chunks=${PRODUCT_CHUNKS:-6}
rm -f "$work/jitter-product.json"
if [ "$product_periods" -gt 0 ]; then
  python3 "$root/benches/peers.py" --jitter-only --cyclictest --neat-rt-bin "$bin" \
    --neat-rt-model "$work/fact" --period-us "$product_us" --periods "$product_periods" \
    --jitter-chunks "$product_chunks" --control-steps 0 --json "$work/jitter-product.json"
fi

# Merge: peers JSON + before rows + product-period jitter + versions.
ROOT="$root" python3 - "$work" "$out" "$bin" <<'EOF'
import json, os, subprocess, sys
from pathlib import Path
work, out, bin_ = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
res = json.loads((work / "peers.json").read_text())
# Per-thread-count rows written above, under one key each (absent: not run).
for key, stem in (("conv_forms", "conv-forms"), ("before", "before")):
    rows = {str(t): json.loads((work / f"{stem}-{t}.json").read_text())
            for t in (1, 2) if (work / f"{stem}-{t}.json").exists()}
    if rows:
        res[key] = rows
if (work / "fact" / "tuning.json").exists():
    res["tuning"] = json.loads((work / "fact" / "tuning.json").read_text())
if (work / "jitter-product.json").exists():
    res["jitter_product_period"] = json.loads((work / "jitter-product.json").read_text())["jitter"]
def cmd(*a):
    try:
        return subprocess.run(a, capture_output=True, text=True, check=True).stdout.strip().splitlines()[0]
    except Exception as e:  # noqa: BLE001 - recorded as text
        return f"unavailable: {e}"
v = res.setdefault("versions", {})
v["rustc"] = cmd("rustc", "--version")
v["rt_tests"] = cmd("dpkg-query", "-W", "rt-tests")
v["tract_onnx"] = cmd("sh", "-c", f"grep -A1 'name = \"tract-onnx\"' {Path(os.environ['ROOT']) / 'Cargo.lock'} | tail -1")
v["neat_rt_bin"] = bin_
cpuinfo = Path("/proc/cpuinfo").read_text().splitlines()
res["machine"]["cpu_flags"] = " ".join(sorted({f for l in cpuinfo
                                              if l.startswith("flags") for f in l.split(":")[1].split()
                                              if f.startswith(("avx", "fma", "sse4", "f16c", "amx"))}))
# Which CPU exactly: the model name alone ("AMD EPYC") does not tell generations apart.
for key, field in (("vendor_id", "cpu_vendor"), ("cpu family", "cpu_family"),
                   ("model", "cpu_model_number"), ("stepping", "cpu_stepping")):
    res["machine"][field] = next((l.split(":", 1)[1].strip() for l in cpuinfo
                                  if ":" in l and l.split(":", 1)[0].strip() == key), "unknown")
out.parent.mkdir(parents=True, exist_ok=True)
tmp = out.with_name(out.name + ".tmp")
tmp.write_text(json.dumps(res, indent=1) + "\n")
os.replace(tmp, out)
print(f"wrote {out}")
EOF
