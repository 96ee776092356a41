#!/usr/bin/env bash
# Runs every test of neat-rt: the cargo workspace tests here, then the vcan
# hardware-in-the-loop tests (inside a QEMU guest when this kernel has no vcan).
# Opt in: NEAT_TEST_ARM=1 adds the aarch64 suite under qemu-user
# (tests/arm/run.sh), NEAT_TEST_DEB=1 the Debian package test
# (deploy/test-deb.sh); each is also runnable by itself.
# Installs what it needs (Debian packages) on a fresh machine.
set -euo pipefail
cd "$(dirname "$0")/.."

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

# Style and lint gates first: they fail in minutes, not after the long tests.
if cargo fmt --version >/dev/null 2>&1; then
  echo "== cargo fmt --check"
  cargo fmt --all --check
else
  echo "== cargo fmt: rustfmt not installed, skipped"
fi
if cargo clippy --version >/dev/null 2>&1; then
  echo "== cargo clippy (warnings are errors)"
  cargo clippy --workspace --all-targets --locked -- -D warnings 2>&1
else
  echo "== cargo clippy: not installed, skipped"
fi

echo "== cargo test --workspace"
cargo test --workspace --locked 2>&1

if [[ -x tests/vm/run.sh ]]; then
  echo "== vcan tests"
  tests/vm/run.sh
fi

if [[ -n "${NEAT_TEST_ARM:-}" ]]; then
  echo "== aarch64: cross build, tests under qemu-user, cross-architecture comparison"
  tests/arm/run.sh
else
  echo "== aarch64 suite: not run (NEAT_TEST_ARM=1 or tests/arm/run.sh)"
fi

if [[ -n "${NEAT_TEST_DEB:-}" ]]; then
  echo "== Debian package: systemd-analyze verify, dpkg -i in a clean root, ExecStart"
  deploy/test-deb.sh
else
  echo "== Debian package test: not run (NEAT_TEST_DEB=1 or deploy/test-deb.sh)"
fi
