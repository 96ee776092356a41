#!/usr/bin/env bash
# Power cut of the flight recorder, measured: a QEMU guest (Debian's stock
# kernel, busybox initramfs, as in tests/vm/run.sh) mounts an ext4 virtio
# disk made here with mkfs.ext4, runs `neat-rt run` (scripted perception,
# virtual bus, 50 ms period) recording telemetry, log and CAN log there, and
# QEMU is killed with SIGKILL at a random moment: the guest's page cache and
# everything it had not yet written are gone, what it wrote to the disk is in
# the image. The image is then recovered on the host the way a boot would do
# it (`e2fsck -fy` replays the journal; no root, no mount), the files are
# copied out with `debugfs -R rdump`, decoded with `neat-rt log export`, and
# the loss measured: the time from the last recovered tick to the kill, in
# guest CLOCK_MONOTONIC (tests/vm/power_cut_rounds.py: the guest prints its
# clock to the serial console every few ms, the host stamps the lines on
# arrival and so maps its kill moment into guest time).
#
# It fails unless every round recovered contiguous ticks and lost at most one
# `logging.sync_period_ms` plus POWER_CUT_SLACK_MS (the drain, the tick in
# flight, the sync's own duration in an emulated guest); the rounds' figures
# go to $POWER_CUT_OUT (JSON) and stdout.
#
# Environment (all optional):
#   POWER_CUT_ROUNDS=5         kills
#   POWER_CUT_SYNC_MS=1000     logging.sync_period_ms in the guest
#   POWER_CUT_SLACK_MS=300     allowed beyond one sync period
#   POWER_CUT_OUT=target/vm/power-cut/result.json
#   POWER_CUT_EXPECT_FAIL=1    invert the verdict (a run with the sync off
#                              must exceed the bound: the test can fail)
#   POWER_CUT_NEAT_RT=PATH     a built neat-rt (default: built here, test profile)
#   VM_WORK=target/vm          work folder (kernel cache in VM_WORK/power-cut)
#   VM_KERNEL_REFRESH=1        fetch the kernel package again
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
cd "$ROOT"
VM_WORK=${VM_WORK:-$ROOT/target/vm}
W=$VM_WORK/power-cut
ROUNDS=${POWER_CUT_ROUNDS:-5}
SYNC_MS=${POWER_CUT_SYNC_MS:-1000}
SLACK_MS=${POWER_CUT_SLACK_MS:-300}
OUT=${POWER_CUT_OUT:-$W/result.json}
mkdir -p "$W"

say() { echo "power-cut: $*"; }
die() { echo "power-cut: error: $*" >&2; exit 2; }

need=()
for c in qemu-system-x86_64:qemu-system-x86 cpio:cpio mkfs.ext4:e2fsprogs debugfs:e2fsprogs \
  e2fsck:e2fsprogs python3:python3; do
  command -v "${c%%:*}" >/dev/null || PATH=$PATH:/sbin:/usr/sbin command -v "${c%%:*}" >/dev/null || need+=("${c#*:}")
done
[[ -x /bin/busybox ]] && ! ldd /bin/busybox >/dev/null 2>&1 || need+=(busybox-static)
if ((${#need[@]})); then
  say "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${need[@]}" >/dev/null
fi
export PATH=$PATH:/sbin:/usr/sbin

# The test profile's neat-rt (what `cargo test` builds; a plain `cargo build`
# resolves other features and would build every dependency again).
# POWER_CUT_NEAT_RT names a built one instead.
NEAT_RT=${POWER_CUT_NEAT_RT:-}
if [[ -z "$NEAT_RT" ]]; then
  say "building neat-rt (test profile)"
  cargo test --workspace --locked --test recorder_rss --no-run --message-format=json-render-diagnostics \
    >"$W/build.jsonl" || die "cargo test --no-run failed"
  NEAT_RT=$(python3 -c '
import json, sys
for line in open(sys.argv[1]):
    try:
        m = json.loads(line)
    except ValueError:
        continue
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "neat-rt":
        print(m["executable"])' "$W/build.jsonl" | tail -1)
fi
[[ -x "$NEAT_RT" ]] || die "no neat-rt executable in the build output"

# ------------------------------------------------------------------ kernel
# Debian's stock kernel (downloaded, not installed): the ELF vmlinux for PVH
# boot and the block-device modules, in dependency order (each .ko's
# `depends=`; ext4 and jbd2 take the crc32c shash, a soft dependency).
MODS="crc32c_generic crc16 mbcache jbd2 ext4 virtio_ring virtio virtio_pci_modern_dev virtio_pci_legacy_dev virtio_pci virtio_blk"
K=$W/kernel
if [[ -n "${VM_KERNEL_REFRESH:-}" || ! -s "$K/vmlinux" || ! -s "$K/modules/virtio_blk.ko" ]]; then
  rm -rf "$K"; mkdir -p "$K/modules"
  kpkg() { apt-cache depends linux-image-amd64 2>/dev/null | awk '/Depends: linux-image-[0-9]/{print $2; exit}'; }
  KPKG=$(kpkg)
  [[ -n "$KPKG" ]] || { apt-get update -q >/dev/null; KPKG=$(kpkg); }
  [[ -n "$KPKG" ]] || die "apt-cache knows no linux-image-amd64 dependency"
  (cd "$K" && apt-get download -q "$KPKG" >/dev/null 2>&1) || die "apt-get download $KPKG failed"
  mkdir "$K/x"
  dpkg-deb --fsys-tarfile "$K"/linux-image-*.deb | tar -x -C "$K/x" --wildcards \
    './boot/vmlinuz-*' './lib/modules/*/kernel/fs/*' './lib/modules/*/kernel/lib/*' \
    './lib/modules/*/kernel/crypto/*' './lib/modules/*/kernel/drivers/virtio/*' \
    './lib/modules/*/kernel/drivers/block/*'
  VZ=$(ls "$K"/x/boot/vmlinuz-* | head -1)
  for fmt in 'xz:\xfd\x37\x7a\x58\x5a\x00' 'zstd:\x28\xb5\x2f\xfd' 'gzip:\x1f\x8b\x08'; do
    for pos in $(LC_ALL=C grep -obUaP "${fmt#*:}" "$VZ" | cut -d: -f1); do
      tail -c +$((pos + 1)) "$VZ" | ${fmt%%:*} -dc >"$K/vmlinux" 2>/dev/null || true
      [[ "$(head -c 4 "$K/vmlinux" | od -An -tx1 | tr -d ' ')" == 7f454c46 ]] && break 2
    done
  done
  [[ "$(head -c 4 "$K/vmlinux" | od -An -tx1 | tr -d ' ')" == 7f454c46 ]] || die "cannot extract vmlinux from $VZ"
  MODDIR=$(ls -d "$K"/x/lib/modules/*)
  for m in $MODS; do
    f=$(find "$MODDIR" -name "$m.ko*" | head -1)
    [[ -n "$f" ]] || die "module $m is not in $KPKG"
    case "$f" in
      *.ko) cp "$f" "$K/modules/$m.ko" ;;
      *.ko.xz) xz -dc "$f" >"$K/modules/$m.ko" ;;
      *.ko.zst) zstd -qdc "$f" >"$K/modules/$m.ko" ;;
      *.ko.gz) gzip -dc "$f" >"$K/modules/$m.ko" ;;
    esac
  done
  echo "$KPKG" >"$K/package"
  rm -rf "$K/x" "$K"/*.deb
fi
say "kernel $(cat "$K/package")"

# ------------------------------------------------------------------ initramfs
R=$W/root
rm -rf "$R"; mkdir -p "$R"/{bin,dev,proc,sys,tmp,rec,etc,lib/modules,usr/bin}
cp /bin/busybox "$R/bin/busybox"
for a in $("$R/bin/busybox" --list); do [[ -e "$R/bin/$a" ]] || ln -s busybox "$R/bin/$a"; done
cp "$K"/modules/*.ko "$R/lib/modules/"
install -D -m 755 "$NEAT_RT" "$R/usr/bin/neat-rt"
strip --strip-debug "$R/usr/bin/neat-rt" 2>/dev/null || true
ldd "$NEAT_RT" 2>/dev/null | grep -o '/[^ ]*' | while read -r lib; do
  [[ -e "$R$lib" ]] || { mkdir -p "$R$(dirname "$lib")"; cp -L "$lib" "$R$lib"; }
done
cat >"$R/etc/neat.toml" <<EOF
[control]
period_ms = 50.0
max_perception_age_ms = 500.0

[can]
transport = "virtual"

[perception]
mode = "scripted"

[realtime]
cpu_latency_request = false

[realtime.control]
fifo_priority = 0
mlockall = false

[realtime.perception]
fifo_priority = 0

[logging]
telemetry = "/rec/telemetry.bin"
log = "/rec/rt.log"
can = true
sync_period_ms = $SYNC_MS
EOF
cat >"$R/init" <<EOF
#!/bin/sh
export PATH=/usr/bin:/bin HOME=/tmp
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
for m in $MODS; do insmod /lib/modules/\$m.ko || echo "PC-FAILED insmod \$m"; done
mount -t ext4 /dev/vda /rec || echo "PC-FAILED mount"
neat-rt run --config /etc/neat.toml >/tmp/run.out 2>&1 &
# Running once the first telemetry is on its way to the disk.
n=0
while [ ! -s /rec/telemetry.bin ] && [ \$n -lt 3000 ]; do usleep 10000; n=\$((n + 1)); done
[ -s /rec/telemetry.bin ] || { echo "PC-FAILED no telemetry"; cat /tmp/run.out; poweroff -f; }
echo "PC-RUNNING"
# Guest CLOCK_MONOTONIC (uptime: nothing suspends) on the console every few
# ms: the host stamps each line on arrival and so maps its kill into guest time.
while read up _ </proc/uptime; do echo "PC-T \$up"; usleep 3000; done
EOF
chmod 755 "$R/init"
(cd "$R" && find . -print0 | cpio --null -o -H newc --quiet) >"$W/initramfs.cpio"
rm -rf "$R"

# ------------------------------------------------------------------ rounds
if grep -qwE 'vmx|svm' /proc/cpuinfo && [[ -r /dev/kvm && -w /dev/kvm ]]; then ACCEL=kvm; else ACCEL=tcg; fi
say "$ROUNDS rounds ($ACCEL), logging.sync_period_ms = $SYNC_MS"
python3 tests/vm/power_cut_rounds.py "$W" "$K" "$NEAT_RT" "$ROUNDS" "$SYNC_MS" "$SLACK_MS" "$OUT" \
  "$ACCEL" "${POWER_CUT_EXPECT_FAIL:-}"
