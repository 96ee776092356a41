# shellcheck shell=bash
# VM_ARCH=arm64 for tests/vm/run.sh (sourced by it; not run by itself): the
# vcan tests built for aarch64-unknown-linux-gnu, in a guest that boots
# Debian's arm64 kernel under `qemu-system-aarch64 -M virt` (TCG).
#
# What differs from the x86_64 guest, each in one function below:
#   arm64_setup     the cross build (target dir target/arm, as tests/arm/run.sh,
#                   so the two share one build), qemu-user to list the tests
#                   on the host, the packages; the guest is always used
#   arm64_kernel    linux-image-<version>-arm64 (downloaded, not installed):
#                   its Image is already uncompressed, booted as is
#   arm64_userland  busybox-static and can-utils of the arm64 archive
#   arm64_libs      the shared libraries of an aarch64 executable, from the
#                   cross sysroot (`ldd` cannot read a foreign binary)
#   arm64_boot      qemu-system-aarch64 -M virt, PL011 console (ttyAMA0)
# Extra knob: VM_ARM64_CPU (default cortex-a72: generic NEON, no SVE; tract
# picks its kernels from the guest's /proc/cpuinfo).

ARM64_TRIPLE=aarch64-unknown-linux-gnu
ARM64_SYSROOT=/usr/aarch64-linux-gnu
# The CAN modules the guest loads (the x86_64 guest's list).
ARM64_MODULES=(net/can/can net/can/can-raw drivers/net/can/dev/can-dev drivers/net/can/vcan)

arm64_setup() {
  ARM64_TARGET_DIR=$ROOT/target/arm
  CARGO_ARGS+=(--target "$ARM64_TRIPLE" --target-dir "$ARM64_TARGET_DIR")
  RUN_EXE=(qemu-aarch64 -L "$ARM64_SYSROOT")
  STRIP=aarch64-linux-gnu-strip
  VM_FORCE=1
  ACCEL=tcg
}

# Debian packages and the Rust target the arm64 guest needs (added to need[]).
arm64_need() {
  command -v qemu-system-aarch64 >/dev/null || need+=(qemu-system-arm)
  command -v qemu-aarch64 >/dev/null || need+=(qemu-user)
  command -v aarch64-linux-gnu-gcc >/dev/null || need+=(gcc-aarch64-linux-gnu)
  [[ -e $ARM64_SYSROOT/lib/libc.so.6 ]] || need+=(libc6-dev-arm64-cross)
  rustup target list --installed 2>/dev/null | grep -qx "$ARM64_TRIPLE" || rustup target add "$ARM64_TRIPLE"
}

# apt-get download of arm64 packages: the foreign architecture must be known to apt.
arm64_apt() {
  if ! dpkg --print-foreign-architectures | grep -qx arm64; then
    dpkg --add-architecture arm64
    apt-get update -q >/dev/null
  fi
}

# arm64_kernel DIR: Image and the CAN modules into DIR (cached like the x86_64 kernel).
arm64_kernel() {
  local K=$1 kpkg moddir m f n T0
  if [[ -z "${VM_KERNEL_REFRESH:-}" && -s "$K/Image" && -s "$K/modules/vcan.ko" ]]; then
    say "kernel: cached $(cat "$K/package" 2>/dev/null)"
    return
  fi
  T0=$(t)
  arm64_apt
  rm -rf "$K"
  mkdir -p "$K/modules"
  kpkg=$(apt-cache depends linux-image-arm64:arm64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2; exit}')
  [[ -n "$kpkg" ]] || { apt-get update -q >/dev/null; kpkg=$(apt-cache depends linux-image-arm64:arm64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2; exit}'); }
  [[ -n "$kpkg" ]] || die "apt-cache knows no linux-image-arm64 dependency"
  kpkg=${kpkg%:arm64}
  (cd "$K" && apt-get download -q "$kpkg:arm64" >/dev/null 2>&1) || die "apt-get download $kpkg:arm64 failed"
  mkdir "$K/x"
  dpkg-deb --fsys-tarfile "$K"/linux-image-*.deb | tar -x -C "$K/x" --wildcards \
    './boot/vmlinuz-*' './lib/modules/*/kernel/net/can/*' \
    './lib/modules/*/kernel/drivers/net/can/vcan.ko*' './lib/modules/*/kernel/drivers/net/can/dev/*'
  # Debian's arm64 vmlinuz is the plain Image ("ARM\x64" at offset 56); a
  # gzip one is unpacked, since qemu's -kernel wants the Image itself.
  f=$(ls "$K"/x/boot/vmlinuz-* | head -1)
  case "$(head -c 2 "$f" | od -An -tx1 | tr -d ' ')" in
    1f8b) gzip -dc "$f" >"$K/Image" ;;
    *) cp "$f" "$K/Image" ;;
  esac
  [[ "$(tail -c +57 "$K/Image" | head -c 4 | od -An -tx1 | tr -d ' ')" == 41524d64 ]] ||
    die "$f: not an arm64 kernel Image"
  moddir=$(ls -d "$K"/x/lib/modules/*)
  for m in "${ARM64_MODULES[@]}"; do
    f=$(ls "$moddir/kernel/$m".ko* | head -1)
    n=$(basename "$m").ko
    case "$f" in
      *.ko) cp "$f" "$K/modules/$n" ;;
      *.ko.xz) xz -dc "$f" >"$K/modules/$n" ;;
      *.ko.zst) zstd -qdc "$f" >"$K/modules/$n" ;;
      *.ko.gz) gzip -dc "$f" >"$K/modules/$n" ;;
    esac
  done
  echo "$kpkg" >"$K/package"
  rm -rf "$K/x" "$K"/*.deb
  say "TIME kernel download+extract ($kpkg): $(el "$T0") s"
}

# arm64_userland DIR: busybox-static and can-utils for arm64 unpacked into DIR
# (cached); sets BUSYBOX.
arm64_userland() {
  local U=$1 p
  if [[ -n "${VM_KERNEL_REFRESH:-}" || ! -x "$U/bin/busybox" || ! -x "$U/usr/bin/candump" ]]; then
    arm64_apt
    rm -rf "$U" "$U.debs"
    mkdir -p "$U" "$U.debs"
    (cd "$U.debs" && apt-get download -q busybox-static:arm64 can-utils:arm64 >/dev/null 2>&1) ||
      die "apt-get download busybox-static:arm64 can-utils:arm64 failed"
    for p in "$U.debs"/*.deb; do dpkg-deb -x "$p" "$U"; done
    rm -rf "$U.debs"
  fi
  BUSYBOX=$U/bin/busybox
}

# The tool a guest test runs (can-utils), for the guest's architecture.
arm64_tool() { echo "$ARM64_USERLAND/usr/bin/$1"; }

# arm64_libs EXE: every shared library EXE needs (NEEDED, recursively) and
# its program interpreter, from the cross sysroot, at the paths the arm64
# loader searches (/lib/aarch64-linux-gnu, /lib/ld-linux-aarch64.so.1).
arm64_libs() {
  local lib interp
  interp=$(aarch64-linux-gnu-readelf -l "$1" 2>/dev/null | sed -n 's/.*Requesting program interpreter: \(.*\)]/\1/p')
  if [[ -n "$interp" && ! -e "$R$interp" ]]; then
    install -D -m 755 "$ARM64_SYSROOT/lib/$(basename "$interp")" "$R$interp"
  fi
  for lib in $(aarch64-linux-gnu-readelf -d "$1" 2>/dev/null | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p'); do
    [[ -e "$R/lib/aarch64-linux-gnu/$lib" ]] && continue
    [[ -e "$ARM64_SYSROOT/lib/$lib" ]] || die "$1 needs $lib, which $ARM64_SYSROOT/lib lacks"
    install -D -m 755 "$(readlink -f "$ARM64_SYSROOT/lib/$lib")" "$R/lib/aarch64-linux-gnu/$lib"
    arm64_libs "$ARM64_SYSROOT/lib/$lib"
  done
}

# The qemu command and accelerator, the kernel and the console.
arm64_boot() {
  QEMU_SYS=(qemu-system-aarch64 -M virt)
  ACC=(-accel tcg,thread=multi -cpu "${VM_ARM64_CPU:-cortex-a72}")
  KERNEL_IMG=$K/Image
  CONSOLE=ttyAMA0
}
