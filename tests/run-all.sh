#!/usr/bin/env bash
# Runs every test of neat-rt: the cargo workspace tests here, then the vcan
# hardware-in-the-loop tests (inside a QEMU guest when this kernel has no vcan).
# Then the aarch64 CI subset under qemu-user (tests/arm/run.sh; NEAT_TEST_ARM=all
# for everything, =0 for nothing). Opt in: NEAT_TEST_VM_ARM64=1 the vcan tests in the arm64 guest,
# NEAT_TEST_DEB=1 the Debian package test (deploy/test-deb.sh); each is also
# runnable by itself.
# Installs what it needs (Debian packages) on a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."

# A clean clone builds everything under target/ (test binaries and guest
# images take several GB); incremental caches only pay off for repeated local builds.
export CARGO_INCREMENTAL=${CARGO_INCREMENTAL:-0}
free_gb=$(df -Pk . | awk 'NR == 2 { printf "%d", $4 / 1048576 }')
echo "== disk: ${free_gb} GB free under $PWD"
if ((free_gb < 12)); then
  echo "== warning: less than 12 GB free; the build and the guest images may not fit"
fi

need_pkgs=()
# libclang-dev and linux-libc-dev: the `v4l` crate generates its V4L2
# bindings from <linux/videodev2.h> with bindgen at build time.
for p in can-utils fonts-dejavu-core libclang-dev linux-libc-dev; do dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p"); done
if ((${#need_pkgs[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi

# The MCAP export test reads the file back with the `mcap` Python package.
python3 -c 'import mcap' 2>/dev/null || python3 -m pip install -q mcap || echo "== pip install mcap failed; the MCAP read-back test will fail"
# The CAN log test decodes the candump log with the `cantools` Python package.
python3 -c 'import cantools' 2>/dev/null || python3 -m pip install -q cantools || echo "== pip install cantools failed; the CAN log read-back is skipped"

# Style and lint gates first: they fail in minutes, not after the long tests.
# A missing rustfmt or clippy is installed, never skipped.
for c in rustfmt clippy; do
  if ! cargo "${c/rustfmt/fmt}" --version >/dev/null 2>&1; then
    echo "== installing $c (rustup component add $c)"
    rustup component add "$c"
  fi
done
echo "== cargo fmt --check"
cargo fmt --all --check
echo "== cargo clippy (warnings are errors)"
cargo clippy --workspace --all-targets --locked -- -D warnings 2>&1

# The safety core alone: the control law and the CAN contract built no_std
# for thumbv7em-none-eabihf (own target dir), and its dependency tree free of
# tract, tokio, serde_json, nalgebra and socketcan.
echo "== safety core: no_std build for a microcontroller, dependency check (tests/core/run.sh)"
tests/core/run.sh

# The long RSS run (tests/recorder_rss.rs, ignored by default) costs little
# CPU: build the tests once here, start it in the background, collect it at
# the end. NEAT_RSS_MINUTES (default 30) sets its length; samples in
# target/rss/rss-samples.json.
echo "== cargo test --workspace --no-run (then the RSS run in the background)"
mkdir -p target/rss
cargo test --workspace --locked --no-run --message-format=json-render-diagnostics >target/rss/build.jsonl
rss_bin=$(python3 -c '
import json, sys
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "recorder_rss":
        print(m["executable"])' target/rss/build.jsonl | tail -1)
NEAT_RSS_OUT=$PWD/target/rss/rss-samples.json "$rss_bin" --ignored --exact rss_stays_flat_over_a_long_run \
  --nocapture >target/rss/rss.log 2>&1 &
rss_pid=$!
trap 'kill "$rss_pid" 2>/dev/null || true' EXIT

echo "== cargo test --workspace"
cargo test --workspace --locked 2>&1

if [[ -x tests/vm/run.sh ]]; then
  # The guest gets what is left of the CI budget less the part that must run
  # after it (the power cut: NEAT_AFTER_GUEST_MIN, 5; the aarch64 subset
  # skips itself when short of time), at most its own default: a guest that
  # runs slower than that (TCG speed depends on the host CPU) fails here with
  # its own message, inside CI's limit.
  left_min=$((${NEAT_CI_BUDGET_MIN:-85} - (SECONDS + 59) / 60 - ${NEAT_AFTER_GUEST_MIN:-5}))
  guest_s=$((left_min * 60))
  ((guest_s < ${VM_TIMEOUT:-2700})) || guest_s=${VM_TIMEOUT:-2700}
  ((guest_s >= 600)) || guest_s=600
  echo "== vcan tests (guest timeout ${guest_s} s, $(((SECONDS + 59) / 60)) min used)"
  VM_TIMEOUT=$guest_s tests/vm/run.sh
fi

if [[ -x tests/vm/power-cut.sh ]]; then
  echo "== power cut: SIGKILL of a QEMU guest recording to an ext4 disk, loss measured"
  tests/vm/power-cut.sh
fi

# aarch64 under qemu-user (tests/arm/run.sh): by default its CI subset (the
# tract-free crates cross-built, their tests under qemu-user, the lockstep CAN
# log byte-identical to this x86_64 build); NEAT_TEST_ARM=all everything
# (the whole workspace, golden numerics on four kernel families), =0 nothing.
# It runs while the RSS run (which needs little CPU) finishes. CI has 90
# minutes: when fewer than NEAT_ARM_CI_MIN (15) minutes are left of
# NEAT_CI_BUDGET_MIN (85) the subset is skipped, and says so.
elapsed_min=$(((SECONDS + 59) / 60))
case "${NEAT_TEST_ARM:-ci}" in
  0) echo "== aarch64 suite: not run (NEAT_TEST_ARM=0)" ;;
  all)
    echo "== aarch64: everything (tests/arm/run.sh --all)"
    tests/arm/run.sh --all ;;
  *)
    if ((elapsed_min + ${NEAT_ARM_CI_MIN:-15} > ${NEAT_CI_BUDGET_MIN:-85})); then
      echo "== aarch64 CI subset: SKIPPED, ${elapsed_min} min used of the ${NEAT_CI_BUDGET_MIN:-85}-min budget"
    else
      echo "== aarch64: cross build of the tract-free crates, their tests under qemu-user, lockstep CAN log against x86_64 (${elapsed_min} min used)"
      tests/arm/run.sh
    fi ;;
esac

# The arm64 vcan guest (VM_ARCH=arm64 tests/vm/run.sh) on the aarch64 build:
# NEAT_TEST_VM_ARM64=1.
if [[ ${NEAT_TEST_VM_ARM64:-0} != 0 ]]; then
  echo "== vcan tests in the arm64 guest"
  VM_ARCH=arm64 tests/vm/run.sh
fi

# The Debian package: systemd-analyze verify, dpkg -i in a clean root,
# ExecStart there (DEB_VCAN=1: also against vcan in the guest).
if [[ ${NEAT_TEST_DEB:-0} != 0 ]]; then
  echo "== Debian package: systemd-analyze verify, dpkg -i in a clean root, ExecStart"
  deploy/test-deb.sh
else
  echo "== Debian package test: not run (NEAT_TEST_DEB=1 or deploy/test-deb.sh)"
fi

echo "== RSS run: waiting for it (started after the build)"
rss_rc=0
wait "$rss_pid" || rss_rc=$?
trap - EXIT
cat target/rss/rss.log
if ((rss_rc != 0)); then
  echo "== RSS run failed (exit $rss_rc)"
  exit 1
fi
