#!/usr/bin/env bash
# Builds the neat-rt Debian package (binary, systemd unit, example config,
# udev rule, sysusers entry, deployment notes) with plain dpkg-deb.
#
#   deploy/build-deb.sh [--arch amd64|arm64|all] [--profile release|dev] [--out DIR]
#
# Defaults: --arch all, --profile release, --out target/deb. arm64 is
# cross-built (toolchain as in tests/arm/run.sh, target dir target/arm). The
# dev profile (dependencies optimised, our code with debug assertions) reuses
# the test build and is what deploy/test-deb.sh packages in CI.
set -euo pipefail
cd "$(dirname "$0")/.."

arches=(amd64 arm64)
profile=release
out=target/deb
while (($#)); do
  case "$1" in
    --arch)
      case "${2:-}" in
        amd64 | arm64) arches=("$2") ;;
        all) arches=(amd64 arm64) ;;
        *) echo "--arch: amd64, arm64 or all, not '${2:-}'" >&2; exit 2 ;;
      esac
      shift 2 ;;
    --profile)
      case "${2:-}" in
        release | dev) profile=$2 ;;
        *) echo "--profile: release or dev, not '${2:-}'" >&2; exit 2 ;;
      esac
      shift 2 ;;
    --out) out=${2:?--out needs a directory}; shift 2 ;;
    *) echo "usage: deploy/build-deb.sh [--arch amd64|arm64|all] [--profile release|dev] [--out DIR]" >&2; exit 2 ;;
  esac
done

version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)
[[ -n "$version" ]] || { echo "no version in Cargo.toml [workspace.package]" >&2; exit 1; }
profile_dir=$([[ $profile == dev ]] && echo debug || echo release)
mkdir -p "$out"

need_pkgs=()
for a in "${arches[@]}"; do
  [[ $a == arm64 ]] && for p in gcc-aarch64-linux-gnu libc6-dev-arm64-cross; do
    dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p")
  done
done
if ((${#need_pkgs[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi

# The binary, for the host or a cross target. The dev binary is the one the
# workspace tests build (same features, so nothing is rebuilt after them).
build_bin() {
  if [[ $profile == dev ]]; then
    cargo test --workspace --locked --no-run "$@" >/dev/null 2>&1 ||
      cargo test --workspace --locked --no-run "$@"
  else
    cargo build --locked --release --bin neat-rt "$@"
  fi
}

for arch in "${arches[@]}"; do
  case "$arch" in
    amd64)
      build_bin
      bin=target/$profile_dir/neat-rt
      objdump=objdump ;;
    arm64)
      rustup target list --installed | grep -qx aarch64-unknown-linux-gnu ||
        rustup target add aarch64-unknown-linux-gnu
      build_bin --target aarch64-unknown-linux-gnu --target-dir target/arm
      bin=target/arm/aarch64-unknown-linux-gnu/$profile_dir/neat-rt
      objdump=aarch64-linux-gnu-objdump ;;
  esac

  stage=$(mktemp -d)
  trap 'rm -rf "$stage"' EXIT
  install -D -m 0755 "$bin" "$stage/usr/bin/neat-rt"
  install -D -m 0644 deploy/neat-rt.service "$stage/usr/lib/systemd/system/neat-rt.service"
  install -D -m 0644 deploy/neat.toml "$stage/etc/neat-rt/neat.toml"
  install -D -m 0644 deploy/60-neat-rt.rules "$stage/usr/lib/udev/rules.d/60-neat-rt.rules"
  install -D -m 0644 deploy/neat-rt.sysusers "$stage/usr/lib/sysusers.d/neat-rt.conf"
  install -D -m 0644 deploy/README.md "$stage/usr/share/doc/neat-rt/README.md"
  printf 'neat-rt\nLicense: MIT (see the source repository)\n' >"$stage/usr/share/doc/neat-rt/copyright"

  # Shared libraries and the newest glibc symbol version the binary needs.
  glibc=$("$objdump" -T "$stage/usr/bin/neat-rt" | grep -o 'GLIBC_[0-9.]*' | sed 's/GLIBC_//' | sort -V | tail -1)
  depends="libc6 (>= ${glibc:-2.31})"
  if "$objdump" -p "$stage/usr/bin/neat-rt" | grep -q 'NEEDED *libgcc_s'; then
    depends="$depends, libgcc-s1"
  fi
  size_kb=$(du -sk "$stage" | cut -f1)

  mkdir -p "$stage/DEBIAN"
  cat >"$stage/DEBIAN/control" <<EOF
Package: neat-rt
Version: $version
Architecture: $arch
Maintainer: neat-rt maintainers <neat-rt@localhost>
Installed-Size: $size_kb
Depends: $depends
Recommends: systemd, can-utils
Section: misc
Priority: optional
Description: NEAT driving network runtime for vehicle computers
 Runs the NEAT network (ICCV 2021) through tract on the CPU, a fixed-point
 NEAT control law at 20 Hz with supervision and safe stop, and acts over
 SocketCAN with end-to-end protection. Ships the systemd unit neat-rt.service
 (real-time limits, watchdog) and the commented /etc/neat-rt/neat.toml.
EOF
  echo /etc/neat-rt/neat.toml >"$stage/DEBIAN/conffiles"
  cat >"$stage/DEBIAN/postinst" <<'EOF'
#!/bin/sh
# The service user, then (on a running system) udev and systemd reload.
# Honours $DPKG_ROOT (dpkg --root with --force-script-chrootless).
set -e
root="${DPKG_ROOT:-}"
if [ "$1" = configure ]; then
  if command -v systemd-sysusers >/dev/null 2>&1; then
    systemd-sysusers --root="${root:-/}" "$root/usr/lib/sysusers.d/neat-rt.conf"
  elif ! grep -q '^neat-rt:' "$root/etc/passwd" 2>/dev/null; then
    useradd ${root:+--root "$root"} --system --user-group --home-dir /var/lib/neat-rt \
      --no-create-home --shell /usr/sbin/nologin neat-rt
  fi
  if [ -z "$root" ] && [ -d /run/systemd/system ]; then
    systemctl daemon-reload || true
    udevadm control --reload-rules 2>/dev/null || true
    udevadm trigger --subsystem-match=misc --sysname-match=cpu_dma_latency 2>/dev/null || true
  fi
fi
exit 0
EOF
  cat >"$stage/DEBIAN/prerm" <<'EOF'
#!/bin/sh
set -e
if [ "$1" = remove ] && [ -z "${DPKG_ROOT:-}" ] && [ -d /run/systemd/system ]; then
  systemctl stop neat-rt.service 2>/dev/null || true
fi
exit 0
EOF
  chmod 0755 "$stage/DEBIAN/postinst" "$stage/DEBIAN/prerm"
  deb=$out/neat-rt_${version}_${arch}.deb
  dpkg-deb --root-owner-group -Zxz --build "$stage" "$deb" >/dev/null
  rm -rf "$stage"
  trap - EXIT
  echo "$deb ($profile, depends: $depends)"
done
