#!/usr/bin/env bash
# Tests the Debian package (deploy/build-deb.sh):
#  1. amd64: installs it with `dpkg -i` in a clean Debian root (debootstrap
#     minbase of this machine's release, cached in target/deb/), checks the
#     installed unit with `systemd-analyze verify --root` (any warning fails),
#     and runs the unit's ExecStart there as the service user: with
#     --print-config, then a short --ticks run on the virtual bus with
#     scripted perception; then the installed root in the vcan guest
#     (tests/vm/run.sh), where ExecStart runs against vcan0 with
#     `neat-rt plant` as the vehicle (tests/deploy_vcan.rs; with DEB_VCAN=1);
#     then removes the package.
#  2. arm64: the package's contents, and its binary under qemu-user printing
#     the installed config (a foreign-architecture chroot needs binfmt_misc).
# DEB_PROFILE (default dev: the test build, no extra compile) picks the
# binaries; release packages come from deploy/build-deb.sh. DEB_ARCHES
# (default "amd64 arm64") picks what is tested.
set -euo pipefail
cd "$(dirname "$0")/.."

profile=${DEB_PROFILE:-dev}
read -r -a arches <<<"${DEB_ARCHES:-amd64 arm64}"
out=target/deb
mkdir -p "$out"
version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -1)

need_pkgs=()
for p in debootstrap systemd; do dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p"); done
if ((${#need_pkgs[@]})); then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${need_pkgs[@]}" >/dev/null
fi

work=$(mktemp -d)
cleanup() { rm -rf "$work"; }
trap cleanup EXIT

fail() { echo "deb test: $*" >&2; exit 1; }

for arch in "${arches[@]}"; do
  echo "== deb: build $arch ($profile)"
  deploy/build-deb.sh --arch "$arch" --profile "$profile" --out "$out"
done

if [[ " ${arches[*]} " == *" amd64 "* ]]; then
  deb=$out/neat-rt_${version}_amd64.deb
  echo "== deb: clean root"
  codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-bookworm}")
  cache=$out/root-$codename-minbase.tar
  root=$work/root
  mkdir -p "$root"
  if [[ ! -s $cache ]]; then
    debootstrap --variant=minbase "$codename" "$work/bootstrap" \
      "${DEBOOTSTRAP_MIRROR:-http://deb.debian.org/debian}" >"$work/debootstrap.log" 2>&1 ||
      { tail -20 "$work/debootstrap.log" >&2; fail "debootstrap $codename failed"; }
    tar -C "$work/bootstrap" -cf "$cache" .
    rm -rf "$work/bootstrap"
  fi
  tar -C "$root" -xf "$cache"
  grep -q '^neat-rt:' "$root/etc/passwd" && fail "the clean root already has a neat-rt user"

  echo "== deb: dpkg -i"
  cp "$deb" "$root/tmp/neat-rt.deb"
  chroot "$root" dpkg -i /tmp/neat-rt.deb
  chroot "$root" dpkg -s neat-rt | grep -q '^Status: install ok installed' || fail "not installed"
  grep -q '^neat-rt:' "$root/etc/passwd" || fail "postinst made no neat-rt user"
  unit=$root/usr/lib/systemd/system/neat-rt.service
  [[ -f $unit && -x $root/usr/bin/neat-rt && -f $root/etc/neat-rt/neat.toml ]] || fail "files missing"

  echo "== deb: systemd-analyze verify"
  # The minbase root has no systemd: lend it this machine's units (targets,
  # sockets) without touching the package's files.
  cp -an /usr/lib/systemd/system/. "$root/usr/lib/systemd/system/"
  if ! report=$(systemd-analyze verify --man=no --root="$root" /usr/lib/systemd/system/neat-rt.service 2>&1) ||
    [[ -n "$report" ]]; then
    echo "$report" >&2
    fail "systemd-analyze verify refused or warned about neat-rt.service"
  fi
  echo "neat-rt.service: verified"

  echo "== deb: ExecStart in the root, as the service user"
  exec_start=$(sed -n 's/^ExecStart=//p' "$unit")
  [[ -n "$exec_start" ]] || fail "no ExecStart in the unit"
  user=$(sed -n 's/^User=//p' "$unit")
  workdir=$(sed -n 's/^WorkingDirectory=//p' "$unit")
  # StateDirectory= creates the working directory under systemd; here by hand.
  chroot "$root" install -d -o "$user" -g "$user" "$workdir"
  as_service() { chroot --userspec="$user:$user" "$root" /bin/sh -c "cd '$workdir' && exec $1"; }
  printed=$(as_service "$exec_start --print-config")
  defaults=$(as_service "/usr/bin/neat-rt run --print-config")
  [[ "$printed" == "$defaults" ]] || fail "the installed neat.toml does not print as the defaults"
  grep -qx 'max_steer_delta_per_tick = 0.1' <<<"$printed" || fail "print-config: $printed"
  cat >"$root/etc/neat-rt/virtual.toml" <<'EOF'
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
mlockall = false
EOF
  set +e
  summary=$(as_service "${exec_start/\/etc\/neat-rt\/neat.toml//etc/neat-rt/virtual.toml} --ticks 20" 2>"$work/run.err")
  rc=$?
  set -e
  echo "$summary" | sed 's/^/  /'
  # Nothing answers on the virtual bus, so the inputs time out: a clean stop
  # (0) or a run that ended in a fault's safe stop (6) are both the product
  # working; anything else is not.
  [[ $rc == 0 || $rc == 6 ]] || { cat "$work/run.err" >&2; fail "ExecStart run exited $rc"; }
  grep -q '^ticks  *2[0-9] ' <<<"$summary" || { cat "$work/run.err" >&2; fail "no run summary"; }
  echo "ExecStart ran in the clean root (exit $rc)"

  # The same installed root in the vcan guest: ExecStart against vcan0
  # (tests/deploy_vcan.rs), with DEB_VCAN=1.
  if [[ ${DEB_VCAN:-0} != 0 ]]; then
    echo "== deb: ExecStart in the installed root against vcan (tests/vm/run.sh guest)"
    installed=$out/root-installed
    rm -rf "$installed"
    cp -a "$root" "$installed"
    rm -rf "$installed"/usr/share/{doc,man,info,locale} "$installed"/var/cache/apt/* \
      "$installed"/var/lib/apt/lists/*
    VM_FILTER=deb_exec_start_runs_on_vcan VM_EXTRA_PATHS="$installed" \
      NEAT_DEB_ROOT="$PWD/$installed" tests/vm/run.sh || fail "ExecStart on vcan in the guest failed"
    rm -rf "$installed"
  fi

  echo "== deb: dpkg -r"
  chroot "$root" dpkg -r neat-rt >/dev/null
  [[ ! -e $root/usr/bin/neat-rt && -f $root/etc/neat-rt/neat.toml ]] ||
    fail "remove: binary left behind or conffile gone"
fi

if [[ " ${arches[*]} " == *" arm64 "* ]]; then
  deb=$out/neat-rt_${version}_arm64.deb
  echo "== deb: arm64 package"
  dpkg-deb -f "$deb" Architecture | grep -qx arm64 || fail "$deb: not arm64"
  listing=$(dpkg-deb -c "$deb")
  for f in ./usr/bin/neat-rt ./usr/lib/systemd/system/neat-rt.service ./etc/neat-rt/neat.toml \
    ./usr/lib/udev/rules.d/60-neat-rt.rules ./usr/lib/sysusers.d/neat-rt.conf; do
    grep -q " $f\$" <<<"$listing" || fail "$deb lacks $f"
  done
  dpkg-deb -x "$deb" "$work/arm64"
  file "$work/arm64/usr/bin/neat-rt" | grep -q 'ARM aarch64' || fail "arm64 binary is not aarch64"
  printed=$(QEMU_CPU=cortex-a72 qemu-aarch64 -L /usr/aarch64-linux-gnu "$work/arm64/usr/bin/neat-rt" \
    run --config "$work/arm64/etc/neat-rt/neat.toml" --print-config)
  grep -qx 'max_steer_delta_per_tick = 0.1' <<<"$printed" || fail "arm64 print-config: $printed"
  echo "arm64 package: contents and binary (under qemu-user) ok"
fi
echo "== deb: ok"
