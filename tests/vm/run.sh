#!/usr/bin/env bash
# vcan hardware-in-the-loop harness: runs every vcan-gated test of the workspace
# on real SocketCAN (the kernel's vcan driver).
#
# The kernel this project is usually built on has no CAN support, so the tests
# run inside a small QEMU guest that boots Debian's stock kernel (which ships
# can, can-raw, can-dev and vcan as modules) from an initramfs holding busybox,
# can-utils, the CAN modules, the test binaries with their shared libraries and
# the workspace's source tree (fixtures). On a host where `ip link show vcan0`
# already works, the same binaries run directly instead.
#
# Convention for a vcan test (any crate, unit or integration test):
#     #[test]
#     #[ignore = "needs vcan: tests/vm/run.sh"]
#     fn vcan_<name>() { let iface = std::env::var("NEAT_VCAN_IFACE") ... }
# The harness builds `cargo test --workspace --no-run` (same profile as
# `cargo test`), keeps the binaries whose `--list --ignored` names a `vcan_`
# test, and runs each as `<bin> --ignored vcan_ --test-threads=1` with
# NEAT_VCAN_IFACE=vcan0 and NEAT_VCAN_IFACE2=vcan1, cwd = its package root
# (as cargo does).
#
# Fixtures: test binaries find files through CARGO_MANIFEST_DIR paths baked in
# at compile time. The guest therefore holds the workspace tree (without
# target/, .git and out/) at the same absolute path as on the host, the test
# binaries at their own absolute paths under target/, and an empty
# CARGO_TARGET_TMPDIR (target/tmp). Extra files a test needs from target/ or
# elsewhere (e.g. an exported model) are listed, one path per line relative to
# the workspace root, in tests/vm/extra-paths.txt, or in VM_EXTRA_PATHS
# (space-separated); they are copied to the same absolute path. /tmp in the
# guest lives in the RAM-backed root file system.
#
# Environment (all optional):
#   ACCEL=auto|kvm|tcg   accelerator (auto: KVM only with real VT-x/AMD-V)
#   VM_MEM=4096M         guest memory (a full NEAT model needs >= 2 GiB)
#   VM_SMP=2             guest CPUs (TCG runs them multi-threaded)
#   VM_TIMEOUT=2700      seconds before the guest is killed (TCG is slow)
#   VM_FILTER="vcan_ v4l2_ gnss_"  test name prefixes (space- or `|`-separated),
#                        passed to every binary that has such tests
#   VM_CARGO_ARGS="--workspace"  what to build (e.g. "-p neat-can")
#   VM_WORK=target/vm    work folder; the kernel download is cached in it
#   VM_KERNEL_REFRESH=1  fetch the kernel package again
#   VM_FORCE=1           use the guest even when the host has vcan0
#   VM_KEEP_ROOT=1       keep the unpacked initramfs tree for inspection
#   VM_ARCH=x86_64|arm64 arm64: the tests built for aarch64 in an arm64 guest
#                        (qemu-system-aarch64 -M virt, TCG; tests/vm/arm64.sh);
#                        work folder target/vm-arm64
#   NEAT_*, RUST_LOG, RUST_BACKTRACE  passed to the tests (in the guest too)
#
# Exit status: the guest's (non-zero when any test failed or a step failed),
# 99 when no end marker came back from the guest (crash or timeout).
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
cd "$ROOT"
VM_ARCH=${VM_ARCH:-x86_64}
VM_WORK=${VM_WORK:-$ROOT/target/vm$(if [[ $VM_ARCH == arm64 ]]; then echo -arm64; fi)}
ACCEL=${ACCEL:-auto}
VM_MEM=${VM_MEM:-4096M}
VM_TIMEOUT=${VM_TIMEOUT:-2700}
VM_FILTER=${VM_FILTER:-vcan_ v4l2_ gnss_}
VM_FILTER=${VM_FILTER//|/ }
# GNSS tests need gpsd in the guest, which only the x86_64 guest has.
if [[ $VM_ARCH == arm64 && " $VM_FILTER " == *" gnss_"* ]]; then
  echo "vm: warning: the arm64 guest has no gpsd: gnss_ tests not run"
  VM_FILTER=$(echo "$VM_FILTER" | tr ' ' '\n' | grep -v '^gnss_' | paste -sd' ' || true)
  [[ -n "$VM_FILTER" ]] || { echo "vm: error: no test prefix left in VM_FILTER" >&2; exit 2; }
fi
# One or more name prefixes: each is a libtest filter, together one regex.
read -r -a FILTERS <<<"$VM_FILTER"
FILTER_RE="($(IFS='|'; echo "${FILTERS[*]}"))"
read -r -a CARGO_ARGS <<<"${VM_CARGO_ARGS:---workspace}"
mkdir -p "$VM_WORK"

t() { date +%s.%N; }
el() { awk -v a="$1" -v b="$(t)" 'BEGIN{printf "%.1f", b-a}'; }
say() { echo "vm: $*"; }
die() { echo "vm: error: $*" >&2; exit 2; }
T_ALL=$(t)

# ------------------------------------------------------------------ arch
# How the host runs a test binary (to list its tests), the strip tool, and
# the qemu command, kernel and console of the guest; arm64 overrides them.
RUN_EXE=()
STRIP=strip
BUSYBOX=/bin/busybox
guest_tool() { command -v "$1"; }
case "$VM_ARCH" in
  x86_64) ;;
  arm64)
    . "$ROOT/tests/vm/arm64.sh"
    arm64_setup
    guest_tool() { arm64_tool "$1"; }
    ;;
  *) die "VM_ARCH: x86_64 or arm64, not '$VM_ARCH'" ;;
esac

case " ${RUSTFLAGS:-} ${CARGO_ENCODED_RUSTFLAGS:-} " in
  *target-cpu=native*) die "RUSTFLAGS holds target-cpu=native: the guest CPU may lack those instructions" ;;
esac

# ------------------------------------------------------------------ packages
# Installed only when missing (Debian package names).
need=()
command -v cargo >/dev/null || die "cargo is not on PATH"
command -v python3 >/dev/null || need+=(python3)
command -v candump >/dev/null && command -v log2asc >/dev/null || need+=(can-utils)
# GNSS tests (gnss_*): gpsd reads the plant's NMEA in the guest.
[[ -x /usr/sbin/gpsd ]] && command -v gpspipe >/dev/null || need+=(gpsd gpsd-clients)
if ! ip link show vcan0 >/dev/null 2>&1 || [[ -n "${VM_FORCE:-}" ]]; then
  GUEST=1
  command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
  [[ -x /bin/busybox ]] && ! ldd /bin/busybox >/dev/null 2>&1 || need+=(busybox-static)
  command -v cpio >/dev/null || need+=(cpio)
  command -v zstd >/dev/null || need+=(zstd)
  command -v xz >/dev/null || need+=(xz-utils)
  [[ $VM_ARCH == arm64 ]] && arm64_need
else
  GUEST=
fi
if ((${#need[@]})); then
  T0=$(t)
  say "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
  say "TIME apt-install: $(el "$T0") s"
fi

# ------------------------------------------------------------------ build
# Same profile as `cargo test`; JSON lists every test executable and its package.
T0=$(t)
say "building test binaries: cargo test ${CARGO_ARGS[*]} --no-run"
cargo test "${CARGO_ARGS[@]}" --no-run --message-format=json-render-diagnostics \
  >"$VM_WORK/build.jsonl" || die "cargo test --no-run failed"
python3 - "$VM_WORK/build.jsonl" "$VM_WORK/pkg-bins.txt" >"$VM_WORK/all-bins.txt" <<'EOF'
import json, os, sys, tomllib
seen = set()
bins_out = open(sys.argv[2], "w")
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") != "compiler-artifact":
        continue
    exe = m.get("executable")
    if not exe or exe in seen:
        continue
    seen.add(exe)
    if not m.get("profile", {}).get("test"):
        # A package binary (CARGO_BIN_EXE_<name> of integration tests).
        if "bin" in m["target"]["kind"]:
            print(exe, file=bins_out)
        continue
    # package name from the manifest, as CARGO_PKG_NAME would be
    with open(m["manifest_path"], "rb") as f:
        pkgname = tomllib.load(f)["package"]["name"]
    print(exe, os.path.dirname(m["manifest_path"]), pkgname, m["target"]["name"])
EOF
T_BUILD=$(el "$T0")
say "TIME build: $T_BUILD s ($(wc -l <"$VM_WORK/all-bins.txt") test binaries)"

# ------------------------------------------------------------------ select
# Binaries with at least one ignored test named vcan_*: "<path>: test" lines.
: >"$VM_WORK/bins.txt"
ntests=0
while read -r exe dir pkg name; do
  n=$( (cd "$dir" && "${RUN_EXE[@]}" "$exe" --list --ignored 2>/dev/null) | grep -cE "(^|::)${FILTER_RE}[^ ]*: test$" || true)
  if ((n > 0)); then
    echo "$exe $dir $pkg $name" >>"$VM_WORK/bins.txt"
    ntests=$((ntests + n))
    say "selected $pkg/$name: $n vcan test(s)"
  fi
done <"$VM_WORK/all-bins.txt"
nbins=$(wc -l <"$VM_WORK/bins.txt")
((nbins > 0)) || die "no test binary has an ignored ${VM_FILTER}* test (expected at least tests/vcan_smoke.rs)"
say "$ntests vcan tests in $nbins binaries"

# Environment for the tests (host and guest alike).
test_env=(NEAT_VCAN_IFACE=vcan0 NEAT_VCAN_IFACE2=vcan1 "RUST_BACKTRACE=${RUST_BACKTRACE:-1}")
while IFS='=' read -r k v; do
  case "$k" in NEAT_VCAN_IFACE | NEAT_VCAN_IFACE2) ;; NEAT_* | RUST_LOG) test_env+=("$k=$v") ;; esac
done < <(env)

summarise() {  # summarise LOG: cargo's result lines and the totals
  local log=$1
  echo "== vcan test summary"
  grep -E '^(VM-BIN-BEGIN|test result:|VM-BIN-END)' "$log" | sed 's/^VM-BIN-BEGIN /-- /' || true
  awk '/^test result:/ { for (i = 1; i <= NF; i++) { if ($(i) ~ /^passed;?$/) p += $(i-1); if ($(i) ~ /^failed;?$/) f += $(i-1) } }
       END { printf "vm: total: %d passed, %d failed\n", p, f }' "$log"
}

# ------------------------------------------------------------------ direct
if [[ -z "$GUEST" ]]; then
  say "host has vcan0: running the tests directly"
  if [[ ! -e /dev/video5 && "$VM_FILTER" == *v4l2_* ]]; then
    say "warning: host has no vivid nodes (/dev/video0..5): v4l2_ tests not run (VM_FORCE=1 runs the guest)"
    VM_FILTER=$(echo "$VM_FILTER" | tr ' ' '\n' | grep -v '^v4l2_' | paste -sd' ')
    read -r -a FILTERS <<<"$VM_FILTER"
  fi
  ip link show vcan1 >/dev/null 2>&1 || say "warning: host has no vcan1 (tests needing it will fail)"
  rc=0
  T0=$(t)
  : >"$VM_WORK/direct.log"
  while read -r exe dir pkg name; do
    echo "VM-BIN-BEGIN $pkg/$name" | tee -a "$VM_WORK/direct.log"
    set +e
    (cd "$dir" && env "${test_env[@]}" CARGO_MANIFEST_DIR="$dir" CARGO_PKG_NAME="$pkg" \
      "$exe" --ignored "${FILTERS[@]}" --test-threads=1) 2>&1 | tee -a "$VM_WORK/direct.log"
    r=${PIPESTATUS[0]}
    set -e
    echo "VM-BIN-END $pkg/$name rc=$r" | tee -a "$VM_WORK/direct.log"
    ((r == 0)) || rc=1
  done <"$VM_WORK/bins.txt"
  summarise "$VM_WORK/direct.log"
  say "TIME tests: $(el "$T0") s; total $(el "$T_ALL") s"
  exit $rc
fi

# ------------------------------------------------------------------ kernel
# Debian's stock kernel package, downloaded (not installed) and cached:
# the uncompressed ELF vmlinux (PVH boot: no real-mode setup, no in-guest
# decompression) and the four CAN modules, decompressed to plain .ko.
K=$VM_WORK/kernel
VIVID_MODULES="mc videodev rc-core cec v4l2-dv-timings v4l2-tpg videobuf2-common videobuf2-v4l2 videobuf2-memops videobuf2-vmalloc videobuf2-dma-contig vivid"
if [[ $VM_ARCH == arm64 ]]; then
  arm64_kernel "$K"
  ARM64_USERLAND=$VM_WORK/userland
  arm64_userland "$ARM64_USERLAND"
elif [[ -n "${VM_KERNEL_REFRESH:-}" || ! -s "$K/vmlinux" || ! -s "$K/modules/vcan.ko" || ! -s "$K/media/vivid.ko" ]]; then
  T0=$(t)
  rm -rf "$K"; mkdir -p "$K/modules"
  kpkg() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2; exit}'; }
  KPKG=$(kpkg)
  [[ -n "$KPKG" ]] || { apt-get update -q >/dev/null; KPKG=$(kpkg); }
  [[ -n "$KPKG" ]] || die "apt-cache knows no linux-image-amd64 dependency"
  (cd "$K" && apt-get download -q "$KPKG" >/dev/null 2>&1) || die "apt-get download $KPKG failed"
  mkdir "$K/x"
  dpkg-deb --fsys-tarfile "$K"/linux-image-*.deb | tar -x -C "$K/x" --wildcards \
    './boot/vmlinuz-*' './lib/modules/*/kernel/net/can/*' \
    './lib/modules/*/kernel/drivers/net/can/vcan.ko*' './lib/modules/*/kernel/drivers/net/can/dev/*' \
    './lib/modules/*/kernel/drivers/media/*'
  VZ=$(ls "$K"/x/boot/vmlinuz-* | head -1)
  # Find the compressed payload inside the bzImage and unpack it to an ELF.
  for fmt in 'xz:\xfd\x37\x7a\x58\x5a\x00' 'zstd:\x28\xb5\x2f\xfd' 'gzip:\x1f\x8b\x08'; do
    for pos in $(LC_ALL=C grep -obUaP "${fmt#*:}" "$VZ" | cut -d: -f1); do
      tail -c +$((pos + 1)) "$VZ" | ${fmt%%:*} -dc >"$K/vmlinux" 2>/dev/null || true
      [[ "$(head -c 4 "$K/vmlinux" | od -An -tx1 | tr -d ' ')" == 7f454c46 ]] && break 2
    done
  done
  [[ "$(head -c 4 "$K/vmlinux" | od -An -tx1 | tr -d ' ')" == 7f454c46 ]] || die "cannot extract vmlinux from $VZ"
  MODDIR=$(ls -d "$K"/x/lib/modules/*)
  for m in net/can/can net/can/can-raw drivers/net/can/dev/can-dev drivers/net/can/vcan; do
    f=$(ls "$MODDIR/kernel/$m".ko* | head -1); n=$(basename "$m").ko
    case "$f" in
      *.ko) cp "$f" "$K/modules/$n" ;;
      *.ko.xz) xz -dc "$f" >"$K/modules/$n" ;;
      *.ko.zst) zstd -qdc "$f" >"$K/modules/$n" ;;
      *.ko.gz) gzip -dc "$f" >"$K/modules/$n" ;;
    esac
  done
  # Cameras: the virtual video driver vivid and the media modules it needs,
  # in load order (each .ko's depends=).
  mkdir -p "$K/media"
  for m in $VIVID_MODULES; do
    f=$(find "$MODDIR/kernel/drivers/media" -name "$m.ko*" | head -1)
    [[ -n "$f" ]] || die "kernel package has no $m module"
    case "$f" in
      *.ko) cp "$f" "$K/media/$m.ko" ;;
      *.ko.xz) xz -dc "$f" >"$K/media/$m.ko" ;;
      *.ko.zst) zstd -qdc "$f" >"$K/media/$m.ko" ;;
      *.ko.gz) gzip -dc "$f" >"$K/media/$m.ko" ;;
    esac
  done
  echo "$KPKG" >"$K/package"
  rm -rf "$K/x" "$K"/*.deb
  say "TIME kernel download+extract ($KPKG): $(el "$T0") s"
else
  say "kernel: cached $(cat "$K/package" 2>/dev/null)"
fi

# ------------------------------------------------------------------ initramfs
T0=$(t)
R=$VM_WORK/root
rm -rf "$R"; mkdir -p "$R"/{bin,sbin,dev,proc,sys,tmp,run,etc,lib/modules,usr/bin}
cp "$BUSYBOX" "$R/bin/busybox"   # busybox-static: no shared libraries
for a in $("${RUN_EXE[@]}" "$R/bin/busybox" --list); do [[ -e "$R/bin/$a" ]] || ln -s busybox "$R/bin/$a"; done
cp "$K"/modules/*.ko "$R/lib/modules/"
# vivid for the v4l2_* tests (the x86_64 kernel cache; the arm64 guest has none yet).
mkdir -p "$R/lib/modules/media"
if compgen -G "$K/media/*.ko" >/dev/null; then
  cp "$K"/media/*.ko "$R/lib/modules/media/"
  echo "$VIVID_MODULES" >"$R/etc/vm-vivid-modules"
else
  : >"$R/etc/vm-vivid-modules"
fi
echo "root:x:0:0:root:/tmp:/bin/sh" >"$R/etc/passwd"
echo "root:x:0:" >"$R/etc/group"
printf '127.0.0.1 localhost\n::1 localhost\n' >"$R/etc/hosts"

# A dynamically linked executable and every library ldd lists, at the same
# absolute paths (so PT_INTERP /lib64/ld-linux-x86-64.so.2 resolves).
add_exe() {  # add_exe SRC DEST_IN_ROOT
  install -D -m 755 "$1" "$R/$2"
  [[ $VM_ARCH == arm64 ]] && { arm64_libs "$1"; return; }
  ldd "$1" 2>/dev/null | grep -o '/[^ ]*' | while read -r lib; do
    [[ -e "$R$lib" ]] || { mkdir -p "$R$(dirname "$lib")"; cp -L "$lib" "$R$lib"; }
  done
}
for b in candump cansend canplayer log2asc cangen; do add_exe "$(guest_tool $b)" "usr/bin/$b"; done
# gpsd for the gnss_* tests (started by the tests themselves), gpspipe to look at it.
if [[ $VM_ARCH != arm64 ]]; then
  add_exe /usr/sbin/gpsd usr/bin/gpsd
  add_exe "$(command -v gpspipe)" usr/bin/gpspipe
fi

# The workspace tree (fixtures, DBC, ...) at its absolute path, without build outputs.
mkdir -p "$R$ROOT"
tar -C "$ROOT" -c --exclude=./target --exclude=./.git --exclude=./out --exclude=./tmp . | tar -C "$R$ROOT" -x
TARGET_DIR=$(cargo metadata --format-version 1 --no-deps 2>/dev/null |
  python3 -c 'import json,sys; print(json.load(sys.stdin)["target_directory"])')
[[ $VM_ARCH == arm64 ]] && TARGET_DIR=$ARM64_TARGET_DIR
mkdir -p "$R$TARGET_DIR/tmp"
extra=(${VM_EXTRA_PATHS:-})
[[ -f tests/vm/extra-paths.txt ]] && while read -r p; do
  [[ -n "$p" && "$p" != \#* ]] && extra+=("$p")
done <tests/vm/extra-paths.txt
for p in "${extra[@]}"; do
  [[ -e "$ROOT/$p" ]] || die "extra path $p (tests/vm/extra-paths.txt or VM_EXTRA_PATHS) does not exist"
  mkdir -p "$R$(dirname "$ROOT/$p")"; cp -a "$ROOT/$p" "$R$ROOT/$p"
done

# Host halves: a guest test that replays what the host computed (the full
# network, minutes to tens of minutes per frame under TCG depending on the
# host CPU) reads it from target/tmp/vm-inputs, written by the named host
# test of the same binary, run here first.
: >"$VM_WORK/host-halves.txt"
while read -r exe dir pkg name; do
  case "$name" in
    vcan_lockstep_model) echo "$exe $dir lockstep_full_seeded_model_is_deterministic_on_the_virtual_bus" >>"$VM_WORK/host-halves.txt" ;;
  esac
done <"$VM_WORK/bins.txt"
while read -r exe dir test; do
  T0=$(t)
  say "host half: $test"
  (cd "$dir" && "${RUN_EXE[@]}" "$exe" --exact "$test" --test-threads 1 -q) || die "host half $test failed"
  say "TIME host half $test: $(el "$T0") s"
done <"$VM_WORK/host-halves.txt"
if [[ -d "$TARGET_DIR/tmp/vm-inputs" ]]; then
  cp -a "$TARGET_DIR/tmp/vm-inputs" "$R$TARGET_DIR/tmp/"
fi

# Test binaries and the packages' own binaries (CARGO_BIN_EXE_* paths) at
# their absolute paths, stripped of debug info (panic locations are kept:
# they are data, not debug info).
while read -r exe; do
  add_exe "$exe" "$exe"
  "$STRIP" --strip-debug "$R$exe" 2>/dev/null || true
done <"$VM_WORK/pkg-bins.txt"
: >"$R/etc/vm-bins"
while read -r exe dir pkg name; do
  add_exe "$exe" "$exe"
  "$STRIP" --strip-debug "$R$exe" 2>/dev/null || true
  echo "$exe $dir $pkg $name" >>"$R/etc/vm-bins"
done <"$VM_WORK/bins.txt"
: >"$R/etc/vm-env"
for kv in "${test_env[@]}"; do printf 'export %q\n' "$kv" >>"$R/etc/vm-env"; done
printf 'VM_FILTER=%q\n' "$VM_FILTER" >>"$R/etc/vm-env"

cat >"$R/init" <<'EOF'
#!/bin/sh
export PATH=/usr/bin:/bin HOME=/tmp TMPDIR=/tmp
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
chmod 1777 /tmp   # rootfs is RAM already; a tmpfs here would hide packed files under /tmp
mkdir -p /dev/shm && mount -t tmpfs tmpfs /dev/shm
# Pseudo-terminals (the gnss_* tests carry NMEA to gpsd over one).
mkdir -p /dev/pts && mount -t devpts -o ptmxmode=0666 devpts /dev/pts && ln -sf pts/ptmx /dev/ptmx 2>/dev/null
exec </dev/console >/dev/console 2>&1
up() { cut -d' ' -f1 /proc/uptime; }
echo "VM-BOOTED uptime=$(up) kernel=$(uname -r) cpus=$(nproc)"
rc=0
step() { "$@" || { echo "VM-STEP-FAILED($?): $*"; rc=1; }; }
for m in can can-raw can-dev vcan; do step insmod /lib/modules/$m.ko; done
step ip link set lo up
for i in vcan0 vcan1; do step ip link add dev $i type vcan; step ip link set $i up; done
# Cameras: three vivid instances, each one capture and one output node
# (/dev/video0+1, 2+3, 4+5), for the v4l2_* tests.
for m in $(cat /etc/vm-vivid-modules); do
  if [ "$m" = vivid ]; then a="n_devs=3 node_types=0x101,0x101,0x101"; else a=; fi
  step insmod /lib/modules/media/$m.ko $a
done
. /etc/vm-env
grep -E 'MemTotal|MemAvailable' /proc/meminfo | tr -s ' ' | sed 's/^/VM-MEM-BEFORE /'
T_START=$(up)
echo "VM-TESTS-BEGIN uptime=$T_START"
while read -r exe dir pkg name; do
  echo "VM-BIN-BEGIN $pkg/$name"
  t0=$(up)
  cd "$dir"
  CARGO_MANIFEST_DIR="$dir" CARGO_PKG_NAME="$pkg" \
    time -o /tmp/vm-time.txt -v "$exe" --ignored $VM_FILTER --test-threads=1
  r=$?
  cd /
  rss=$(sed -n 's/.*Maximum resident set size (kbytes): *//p' /tmp/vm-time.txt)
  echo "VM-BIN-END $pkg/$name rc=$r seconds=$(awk -v a="$t0" -v b="$(up)" 'BEGIN{printf "%.1f", b-a}') max_rss_kib=${rss:-?}"
  [ "$r" -eq 0 ] || rc=1
done </etc/vm-bins
echo "VM-TESTS-END uptime=$(up)"
grep -E 'MemAvailable' /proc/meminfo | tr -s ' ' | sed 's/^/VM-MEM-AFTER /'
echo "VM-TMP-USED $(du -sk /tmp | cut -f1) KiB"
echo "GUEST-EXIT=$rc"
sync
poweroff -f
EOF
chmod 755 "$R/init"
# Uncompressed cpio: the guest unpacks it without emulated decompression.
(cd "$R" && find . -print0 | cpio --null -o -H newc --quiet) >"$VM_WORK/initramfs.cpio"
T_INITRD=$(el "$T0")
say "TIME initramfs: $T_INITRD s ($(du -sm "$VM_WORK/initramfs.cpio" | cut -f1) MiB)"
[[ -n "${VM_KEEP_ROOT:-}" ]] || rm -rf "$R"

# ------------------------------------------------------------------ boot
# auto: KVM only with real VT-x/AMD-V (vmx/svm in /proc/cpuinfo) and a usable
# /dev/kvm; a /dev/kvm without them (nested sandboxes) cannot run a stock
# kernel, so TCG there. The binaries are built for baseline x86-64 (no
# target-cpu=native), which `-cpu max` under TCG runs.
if [[ "$ACCEL" == auto ]]; then
  if grep -qwE 'vmx|svm' /proc/cpuinfo && [[ -r /dev/kvm && -w /dev/kvm ]]; then ACCEL=kvm; else ACCEL=tcg; fi
fi
if [[ "$ACCEL" == kvm ]]; then
  ACC=(-accel kvm -cpu host); VM_SMP=${VM_SMP:-$(nproc)}
else
  ACC=(-accel tcg,thread=multi -cpu max); VM_SMP=${VM_SMP:-2}
fi
QEMU_SYS=(qemu-system-x86_64)
KERNEL_IMG=$K/vmlinux
CONSOLE=ttyS0
[[ $VM_ARCH == arm64 ]] && arm64_boot
say "booting: $ACCEL, $VM_SMP cpu(s), $VM_MEM, timeout ${VM_TIMEOUT}s"
LOG=$VM_WORK/console.log
T0=$(t)
set +e
timeout "$VM_TIMEOUT" "${QEMU_SYS[@]}" "${ACC[@]}" -m "$VM_MEM" -smp "$VM_SMP" \
  -nographic -nodefaults -serial stdio -no-reboot \
  -kernel "$KERNEL_IMG" -initrd "$VM_WORK/initramfs.cpio" \
  -append "console=$CONSOLE panic=-1 quiet loglevel=3 rdinit=/init" \
  </dev/null 2>&1 | sed -u 's/\x1b\[[0-9;?]*[A-Za-z]//g; s/\x1bc//g; s/\r$//' | tee "$LOG"
qrc=${PIPESTATUS[0]}
set -e
T_VM=$(el "$T0")
summarise "$LOG"
boot=$(sed -n 's/.*VM-BOOTED uptime=\([0-9.]*\).*/\1/p' "$LOG" | tail -1)
tb=$(sed -n 's/.*VM-TESTS-BEGIN uptime=\([0-9.]*\).*/\1/p' "$LOG" | tail -1)
te=$(sed -n 's/.*VM-TESTS-END uptime=\([0-9.]*\).*/\1/p' "$LOG" | tail -1)
[[ -n "$tb" && -n "$te" ]] && tests_s=$(awk -v a="$tb" -v b="$te" 'BEGIN{printf "%.1f", b-a}') || tests_s=?
grep -E '^VM-(MEM|TMP)' "$LOG" | sed 's/^/vm: /' || true
say "TIME build $T_BUILD s, initramfs $T_INITRD s, guest kernel boot ${boot:-?} s, tests $tests_s s, qemu start to exit $T_VM s ($ACCEL), total $(el "$T_ALL") s"
G=$(sed -n 's/^GUEST-EXIT=\([0-9][0-9]*\).*/\1/p' "$LOG" | tail -1)
if [[ -z "$G" ]]; then
  say "no GUEST-EXIT marker (qemu rc=$qrc; 124 = timeout after ${VM_TIMEOUT}s)"
  exit 99
fi
say "guest exit status $G"
exit "$G"
