#!/usr/bin/env bash
# The safety core on its own: builds the core crates (the control law and the
# CAN contract) `no_std` for a Cortex-M4F microcontroller
# (thumbv7em-none-eabihf, without default features, target dir target/thumb so
# the host build is untouched), then checks that the normal dependencies of
# the core, with any features, hold none of the crates that only a vehicle
# computer has: tract, tokio, serde_json, nalgebra, socketcan.
# CORE_CRATES (space-separated package names) overrides the crates checked.
set -euo pipefail
cd "$(dirname "$0")/../.."

target=thumbv7em-none-eabihf
read -r -a crates <<<"${CORE_CRATES:-neat-control neat-can-contract}"
forbidden='^(tract(-[a-z-]+)?|tokio|serde_json|nalgebra|socketcan)$'

pkgs=()
for c in "${crates[@]}"; do pkgs+=(-p "$c"); done

if ! rustup target list --installed | grep -qx "$target"; then
  echo "== installing the $target target (rustup target add $target)"
  rustup target add "$target"
fi

echo "== core crates built no_std for $target: ${crates[*]}"
cargo build --locked --target "$target" --target-dir target/thumb --no-default-features "${pkgs[@]}"
if [[ -z ${CORE_CRATES:-} ]]; then
  echo "== neat-control with its serde feature, no_std for $target"
  cargo build --locked --target "$target" --target-dir target/thumb -p neat-control --features serde
fi

echo "== normal dependencies of the core: none of tract, tokio, serde_json, nalgebra, socketcan"
bad=0
for feat in --no-default-features --all-features; do
  found=$(cargo tree --locked -e normal --target all --prefix none --format '{p}' "$feat" "${pkgs[@]}" |
    awk '{print $1}' | sort -u | grep -E "$forbidden" || true)
  if [[ -n $found ]]; then
    echo "core crates ${crates[*]} ($feat) depend on: $(echo "$found" | tr '\n' ' ')" >&2
    bad=1
  fi
done
exit "$bad"
