#!/usr/bin/env bash
# aarch64 (Arm vehicle computers): cross-builds the workspace and its tests for
# aarch64-unknown-linux-gnu, runs them under qemu-user, and compares the two
# architectures (lockstep CAN log hash, control law output, network outputs).
# Installs what it needs on a fresh Debian machine. Output and timings:
# $ARM_OUT (default target/arm/report).
#
#   tests/arm/run.sh          the CI subset (tests/run-all.sh runs it)
#   tests/arm/run.sh --all    also the parts named under "by hand" below
#
# CI subset, under qemu-user (TCG; -cpu and tract's kernel choice set per part):
#   the cross build of the crates without tract: control, CAN contract, can, models, route,
#   plant, and runtime without its `model` feature (no tract, no V4L2)
#   the lockstep CAN log: byte-identical to x86_64
#   control (its bit-exactness vectors included), can, models, route, plant,
#   runtime: every test of those crates
# By hand (--all): the whole workspace cross-built, and
#   `neat-rt export` and `neat-rt infer` (a53 and generic NEON kernels) as
#   processes; the ONNX files and the network outputs against x86_64
#   `neat-rt control` output: byte-identical to x86_64
#   golden_factored on generic, a53, A55 and SVE2; golden_naive on generic and a53
#   perception, export (other than golden), root tests that run no child
#   process (infer_engine, vcan_lockstep_model on the virtual bus)
# Not under qemu-user: the root tests that start `neat-rt` as a child process
# (bench_cli, can_cli, infer_cli, infer_errors, infer_golden, run_cli, deploy)
# and runtime's recorder_kill (it starts itself again): qemu-user does not
# follow execve into a foreign binary without binfmt_misc, which a container
# cannot register; their subjects are covered here by running `neat-rt
# export`/`infer`/`control` under qemu directly; the vcan ones are for the
# arm64 guest (VM_ARCH=arm64 tests/vm/run.sh).
set -euo pipefail
cd "$(dirname "$0")/../.."

ALL=0
for a in "$@"; do
  case "$a" in
    --all) ALL=1 ;;
    *) echo "usage: tests/arm/run.sh [--all]" >&2; exit 2 ;;
  esac
done

TRIPLE=aarch64-unknown-linux-gnu
SYSROOT=/usr/aarch64-linux-gnu
ARM_TARGET_DIR=${ARM_TARGET_DIR:-target/arm}
ARM_OUT=${ARM_OUT:-$ARM_TARGET_DIR/report}
mkdir -p "$ARM_OUT"
ARM_OUT=$(cd "$ARM_OUT" && pwd)
TIMINGS=$ARM_OUT/timings.txt
: >"$TIMINGS"

# --- timing of each part
step_name=""
step_t0=0
begin() {
  step_name=$1
  step_t0=$(date +%s)
  echo "== arm: $step_name"
}
end() {
  local s=$(($(date +%s) - step_t0))
  printf '%-52s %5d s\n' "$step_name" "$s" | tee -a "$TIMINGS"
}

# --- tools
begin "install cross toolchain and qemu-user"
need_pkgs=()
for p in gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user python3 file; do
  dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p")
done
if ((${#need_pkgs[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi
if ! rustup target list --installed | grep -qx "$TRIPLE"; then
  rustup target add "$TRIPLE"
fi
end

# The linker, runner and C compiler come from .cargo/config.toml.
xcargo() { cargo "$@" --locked --target "$TRIPLE" --target-dir "$ARM_TARGET_DIR"; }
QEMU=(qemu-aarch64 -L "$SYSROOT")

# tract-linalg picks its matrix kernels from the CPU kind (/proc/cpuinfo,
# which under qemu-user is the x86 host's: "Generic") and the HWCAPs qemu
# reports for its -cpu model (qemu's default "max" has SVE2, so tract would
# take its SVE kernels, not NEON). Each family pins both:
#   a53      QEMU_CPU=cortex-a53, TRACT_CPU_AARCH64_KIND=a53: the in-order
#            Cortex-A53 kernels (NXP S32G, R-Car H3's little cores, Pi 3),
#            chosen per product shape by tract's A53 cost model
#   generic  QEMU_CPU=cortex-a72, TRACT_CPU_AARCH64_KIND=a72: the generic NEON
#            kernels (8x8/16x4/64x1 "gen"; A72, A76, Neoverse, Orin's A78AE)
#   a55      QEMU_CPU=cortex-a76 (FP16, dot product), KIND=a55: the A55 kernels
#   sve      QEMU_CPU=max, TRACT_SVE_DISABLE unset: tract's SVE2 tier
family_env() {
  case "$1" in
    a53) echo "QEMU_CPU=cortex-a53 TRACT_CPU_AARCH64_KIND=a53 TRACT_SVE_DISABLE=1 TRACT_SME_DISABLE=1" ;;
    generic) echo "QEMU_CPU=cortex-a72 TRACT_CPU_AARCH64_KIND=a72 TRACT_SVE_DISABLE=1 TRACT_SME_DISABLE=1" ;;
    a55) echo "QEMU_CPU=cortex-a76 TRACT_CPU_AARCH64_KIND=a55 TRACT_SVE_DISABLE=1 TRACT_SME_DISABLE=1" ;;
    sve) echo "QEMU_CPU=max TRACT_CPU_AARCH64_KIND=generic TRACT_SME_DISABLE=1" ;;
  esac
}
in_family() {
  local fam=$1
  shift
  # shellcheck disable=SC2046
  env $(family_env "$fam") "$@"
}

# --- builds
# One build of the test targets; the test executables are then run under
# qemu-user directly (from their package's directory, as cargo does), so that
# no part below rebuilds with another feature set.
# --all builds the whole workspace as `cargo test --workspace` does (so
# deploy/build-deb.sh and VM_ARCH=arm64 tests/vm/run.sh reuse its
# dependencies; the binary is the one `cargo test` builds, not `cargo build`,
# whose feature set differs). The CI subset builds the tract-free crates in
# one invocation (one feature resolution): the runtime without its `model`
# feature, which only the `neat-rt` binary turns on.
CORE_PACKAGES=(neat-control neat-can-contract neat-can neat-models neat-route neat-plant)
: >"$ARM_OUT/build.jsonl"
if ((ALL)); then
  begin "cross build: workspace tests for $TRIPLE"
  xcargo test --workspace --no-run --message-format=json-render-diagnostics >>"$ARM_OUT/build.jsonl"
  end
  ARM_BIN=$ARM_TARGET_DIR/$TRIPLE/debug/neat-rt
  file "$ARM_BIN" | grep -q 'ARM aarch64' || { echo "not an aarch64 binary: $ARM_BIN" >&2; exit 1; }
else
  begin "cross build: ${CORE_PACKAGES[*]} and neat-runtime (without model) tests for $TRIPLE"
  pkg_args=()
  for p in "${CORE_PACKAGES[@]}" neat-runtime; do pkg_args+=(-p "$p"); done
  xcargo test --no-run "${pkg_args[@]}" --message-format=json-render-diagnostics >>"$ARM_OUT/build.jsonl"
  end
fi
# "package:target:kind<TAB>directory<TAB>executable" of every test executable.
python3 - "$ARM_OUT/build.jsonl" >"$ARM_OUT/tests.tsv" <<'PY'
import json, os, sys
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") != "compiler-artifact" or not m.get("executable") or not m["profile"]["test"]:
        continue
    url, _, frag = m["package_id"].rpartition("#")
    pkg = frag.split("@")[0] if "@" in frag else url.rstrip("/").rsplit("/", 1)[-1]
    t = m["target"]
    print(f"{pkg}:{t['name']}:{t['kind'][0]}\t{os.path.dirname(m['manifest_path'])}\t{m['executable']}")
PY

# qemu_test FAMILY PACKAGE:TARGET:KIND [test args]: one test executable under qemu-user.
qemu_test() {
  local fam=$1 key=$2
  shift 2
  local row dir exe
  row=$(grep -P "^\Q$key\E\t" "$ARM_OUT/tests.tsv" | head -1) || { echo "no test executable $key" >&2; return 1; }
  dir=$(cut -f2 <<<"$row")
  exe=$(cut -f3 <<<"$row")
  (cd "$dir" && in_family "$fam" "${QEMU[@]}" "$exe" "$@")
}
# Test executables that start themselves again as a child process: the
# child is an aarch64 executable too, which the host cannot exec without
# binfmt_misc. recorder_kill (kill -9 of a recording run) is therefore run on
# x86_64 only; the recorder's framing and fsync code has no arch-specific part.
QEMU_USER_SKIP=(neat-runtime:recorder_kill:test)
# Every test executable of the packages given (lib unit tests and tests/*.rs),
# one test at a time: the runtime's real-time tests (control periods of tens
# of ms on real threads) share the emulated CPUs with nothing else.
qemu_packages() {
  local fam=$1 pkg key
  shift
  for pkg in "$@"; do
    while read -r key; do
      if [[ " ${QEMU_USER_SKIP[*]} " == *" $key "* ]]; then
        echo "-- $key: skipped under qemu-user (re-executes itself)"
        continue
      fi
      echo "-- $key"
      qemu_test "$fam" "$key" -q --test-threads=1
    done < <(grep -oP "^$pkg:[^\t]+" "$ARM_OUT/tests.tsv")
  done
}

begin "host build: the comparison tests and neat-rt (x86_64)"
# `cargo test` builds the neat-rt binary for the root package's tests, with
# the feature set of `cargo test --workspace` (nothing new after it in CI).
cargo test --workspace --locked --no-run --test cross_arch --test lockstep_log 2>/dev/null
end
X86_BIN=target/debug/neat-rt
CMP=$ARM_OUT/compare
rm -rf "$CMP" && mkdir -p "$CMP"

# --- the lockstep stack: scripted drive, every frame on the bus, both arches
begin "compare: lockstep CAN log"
NEAT_LOCKSTEP_LOG=$CMP/lockstep-x86_64.log cargo test --workspace --locked --test lockstep_log -q >/dev/null
NEAT_LOCKSTEP_LOG=$CMP/lockstep-aarch64.log qemu_test generic neat-runtime:lockstep_log:test -q >/dev/null
status=0
# same_bytes NAME EXT: the x86_64 and aarch64 files of NAME are identical.
same_bytes() {
  local name=$1 ext=$2 a b
  a=$(sha256sum <"$CMP/$name-x86_64.$ext" | cut -d' ' -f1)
  b=$(sha256sum <"$CMP/$name-aarch64.$ext" | cut -d' ' -f1)
  printf '%s-x86_64.%s  %s\n%s-aarch64.%s %s\n' "$name" "$ext" "$a" "$name" "$ext" "$b" | tee -a "$CMP/hashes.txt"
  if [[ "$a" != "$b" ]]; then
    echo "$name: x86_64 and aarch64 differ" >&2
    diff <(head -c 200000 "$CMP/$name-x86_64.$ext") <(head -c 200000 "$CMP/$name-aarch64.$ext") | head -5 >&2 || true
    status=1
  fi
}
same_bytes lockstep log
((status == 0)) && echo "lockstep CAN log ($(wc -l <"$CMP/lockstep-x86_64.log") lines): byte-identical on x86_64 and aarch64"
end

# --- tests under qemu-user
# The control law's float-equivalence property test runs 1e5 sequences on
# x86_64; under emulation the CI subset runs ARM_CONTROL_CASES of them (the
# bit-exactness vectors and the lockstep log pin the arithmetic byte for byte).
if ((!ALL)); then
  export NEAT_CONTROL_CASES=${ARM_CONTROL_CASES:-5000}
fi
begin "qemu: control, CAN contract, can, models, route, plant tests"
qemu_packages generic "${CORE_PACKAGES[@]}"
end

begin "qemu: runtime tests (unit, lockstep, faults, realtime, alloc)"
qemu_packages generic neat-runtime
end

if ((!ALL)); then
  echo "== arm: timings"
  cat "$TIMINGS"
  exit $status
fi

# --- neat-rt as a process, and the comparison with x86_64
begin "qemu: neat-rt export + infer as processes; x86_64 the same"
# The golden fixture's inputs (tests/fixtures/inputs.json).
mapfile -t fixture < <(python3 - <<'PY'
import json
fx = "tests/fixtures/"
v = json.load(open(fx + "inputs.json"))
for i in v["images"]:
    print(fx + i)
print(v["velocity_mps"])
print(",".join(str(x) for x in v["target_point_m"]))
PY
)
front=${fixture[0]} left=${fixture[1]} right=${fixture[2]} speed=${fixture[3]} target=${fixture[4]}
infer_args=(--front "$front" --left "$left" --right "$right" --speed "$speed" --target "$target" --json --raw)
shown() { tail -20 "$1" >&2; echo "failed: see $1" >&2; exit 1; }
in_family generic "${QEMU[@]}" "$ARM_BIN" export --seed 1 --out "$CMP/model-aarch64" \
  >"$CMP/export-aarch64.txt" 2>&1 || shown "$CMP/export-aarch64.txt"
"$X86_BIN" export --seed 1 --out "$CMP/model-x86_64" >"$CMP/export-x86_64.txt" 2>&1 ||
  shown "$CMP/export-x86_64.txt"
for fam in a53 generic; do
  in_family "$fam" env RUST_LOG=tract_linalg=info "${QEMU[@]}" "$ARM_BIN" infer \
    --model "$CMP/model-aarch64" "${infer_args[@]}" >"$CMP/infer-aarch64-$fam.json" \
    2>"$CMP/infer-aarch64-$fam.log" || shown "$CMP/infer-aarch64-$fam.log"
  grep -h 'CPU optimisation' "$CMP/infer-aarch64-$fam.log" | sed "s/^/  $fam: /" | tail -1 || true
done
"$X86_BIN" infer --model "$CMP/model-x86_64" "${infer_args[@]}" >"$CMP/infer-x86_64.json"
end

begin "compare: network outputs, control law"
# Both exports are the same bytes (the exporter is deterministic across hosts).
(cd "$CMP/model-x86_64" && sha256sum -- *.onnx) >"$CMP/model-x86_64.sha256"
(cd "$CMP/model-aarch64" && sha256sum -- *.onnx) >"$CMP/model-aarch64.sha256"
if cmp -s "$CMP/model-x86_64.sha256" "$CMP/model-aarch64.sha256"; then
  echo "exported ONNX files: identical on both architectures"
else
  echo "exported ONNX files differ between x86_64 and aarch64:" >&2
  diff "$CMP/model-x86_64.sha256" "$CMP/model-aarch64.sha256" >&2 || true
  exit 1
fi
NEAT_CROSS_DIR=$CMP cargo test --workspace --locked --test cross_arch -- --ignored --nocapture 2>&1 |
  tee "$CMP/report.txt" | grep -vE '^ *(Compiling|Finished|Running)'
grep -q 'test result: ok. 1 passed' "$CMP/report.txt"

# The fixed-point control law over the inputs of its bit-exactness vectors,
# one controller state for the whole file.
python3 - control/tests/data/control_vectors.jsonl >"$CMP/control-steps.jsonl" <<'PY'
import json, sys
for line in open(sys.argv[1]):
    v = json.loads(line)
    print(json.dumps({k: v[k] for k in ("waypoints", "speed", "target", "red_light")}))
PY
"$X86_BIN" control --input "$CMP/control-steps.jsonl" --raw >"$CMP/control-x86_64.jsonl"
in_family generic "${QEMU[@]}" "$ARM_BIN" control --input "$CMP/control-steps.jsonl" --raw >"$CMP/control-aarch64.jsonl"
same_bytes control jsonl
((status == 0)) && echo "control law output: byte-identical on x86_64 and aarch64"
end

golden() {
  local fam=$1 test=$2
  begin "qemu: golden $test on the $fam kernels"
  qemu_test "$fam" neat-export:golden:test "$test" --exact --nocapture 2>&1 |
    tee "$ARM_OUT/golden-$test-$fam.txt" | grep -E '^golden|test result|panicked|FAILED'
  grep -q 'test result: ok. 1 passed' "$ARM_OUT/golden-$test-$fam.txt"
  end
}
golden generic golden_factored
golden a53 golden_factored
golden generic golden_naive
golden a53 golden_naive
golden a55 golden_factored
golden sve golden_factored
begin "qemu: perception and export tests (all)"
qemu_packages generic neat-perception neat-export
end
begin "qemu: root tests without child processes"
qemu_test generic neat-rt:infer_engine:test
qemu_test generic neat-rt:vcan_lockstep_model:test
end

echo "== arm: timings"
cat "$TIMINGS"
exit $status
