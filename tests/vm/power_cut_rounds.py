#!/usr/bin/env python3
"""The kill rounds of tests/vm/power-cut.sh (which builds the kernel and the
initramfs, then runs this).

Each round: a fresh ext4 image, the guest booted with it as its virtio disk,
QEMU killed with SIGKILL at a random moment 3 to 6 s after the guest started
recording, the image's journal replayed (`e2fsck -fy`, as a boot would), the
files copied out (`debugfs -R rdump`) and exported with `neat-rt log export`.

The kill moment in guest time: the guest prints its uptime (CLOCK_MONOTONIC,
10 ms ticks) to the serial console every few ms, this script stamps each
line with the host's CLOCK_MONOTONIC on arrival. host = guest + offset +
latency (latency >= 0), so the smallest difference over the last seconds is
the offset, and the host's kill time minus it is the kill in guest time.

usage: power_cut_rounds.py WORK KERNEL_DIR NEAT_RT ROUNDS SYNC_MS SLACK_MS OUT ACCEL [EXPECT_FAIL]
"""

import json
import os
import platform
import random
import signal
import statistics
import subprocess
import sys
import threading
import time


def fail(msg, lines=()):
    for _, line in list(lines)[-40:]:
        print("  guest:", line)
    print("power-cut: error:", msg, file=sys.stderr)
    sys.exit(2)


def run(cmd):
    return subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def boot_and_kill(d, img, kernel_dir, work, acc):
    """Boots the guest, kills it at a random moment: (console lines, host kill ns)."""
    q = subprocess.Popen(
        ["qemu-system-x86_64", *acc, "-m", "512M", "-smp", "2", "-display", "none", "-nodefaults",
         "-no-reboot", "-serial", "stdio",
         "-drive", f"file={img},format=raw,if=virtio,cache=writeback",
         "-kernel", os.path.join(kernel_dir, "vmlinux"),
         "-initrd", os.path.join(work, "initramfs.cpio"),
         "-append", "console=ttyS0 panic=-1 quiet loglevel=3 rdinit=/init"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines, running, ended = [], threading.Event(), threading.Event()

    def reader():
        for raw in q.stdout:
            t = time.monotonic_ns()
            line = raw.decode("utf-8", "replace").rstrip("\r\n")
            lines.append((t, line))
            if line.startswith("PC-RUNNING"):
                running.set()
            if line.startswith("PC-FAILED"):
                ended.set()
        ended.set()

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    t0 = time.monotonic()
    while not running.is_set() and not ended.is_set() and time.monotonic() - t0 < 300:
        time.sleep(0.05)
    if not running.is_set():
        q.kill()
        q.wait()
        th.join(5)
        fail(f"{d}: the guest did not start recording", lines)
    time.sleep(3 + 3 * random.random())
    t_kill = time.monotonic_ns()
    os.kill(q.pid, signal.SIGKILL)
    q.wait()
    th.join(5)
    with open(os.path.join(d, "console.txt"), "w") as f:
        f.writelines(f"{t} {line}\n" for t, line in lines)
    return lines, t_kill


def one_round(n, work, kernel_dir, neat_rt, acc):
    d = os.path.join(work, f"round{n}")
    subprocess.run(["rm", "-rf", d], check=True)
    os.makedirs(d)
    img = os.path.join(d, "disk.img")
    with open(img, "wb") as f:
        f.truncate(256 << 20)
    r = run(["mkfs.ext4", "-q", "-F", "-E", "lazy_itable_init=0,lazy_journal_init=0", img])
    if r.returncode:
        fail("mkfs.ext4: " + r.stdout)
    lines, t_kill = boot_and_kill(d, img, kernel_dir, work, acc)
    marks = [(t, round(float(line.split()[1]) * 1e9)) for t, line in lines
             if line.startswith("PC-T ") and len(line.split()) == 2]
    if len(marks) < 20:
        fail(f"round {n}: {len(marks)} clock marks on the console", lines)
    recent = [m for m in marks if m[0] >= t_kill - 10_000_000_000]
    offset = min(t - g for t, g in recent)
    kill_ns = t_kill - offset
    run(["e2fsck", "-fy", img])  # exit 1: the journal was replayed
    rec = os.path.join(d, "rec")
    os.makedirs(rec)
    run(["debugfs", "-R", f"rdump / {rec}", img])
    jl = os.path.join(d, "export.jsonl")
    r = run([neat_rt, "log", "export", "--format", "json",
             "--telemetry", os.path.join(rec, "telemetry.bin"),
             "--log", os.path.join(rec, "rt.log"), "--out", jl])
    if r.returncode:
        fail(f"round {n}: the recovered recording does not export: {r.stdout}")
    msgs = [json.loads(line) for line in open(jl)]
    ticks = [m for m in msgs if "woke_mono_ns" in m]
    events = [m for m in msgs if "callsite" in m]
    if not ticks:
        fail(f"round {n}: no tick recovered")
    ids = [t["tick"] for t in ticks]
    last = ticks[-1]
    res = {
        "round": n,
        "ticks_recovered": len(ids),
        "ticks_contiguous": ids == list(range(len(ids))),
        "lost_ms": (kill_ns - last["woke_mono_ns"]) / 1e6,
        "kill_after_last_console_mark_ms": (kill_ns - marks[-1][1]) / 1e6,
    }
    if events:
        res["log_lost_ms"] = (kill_ns - max(e["t_mono_ns"] for e in events)) / 1e6
    can = os.path.join(rec, "can.log")
    if os.path.exists(can) and last.get("t_utc_ns"):
        rows = [line for line in open(can) if line.startswith("(")]
        if rows:
            secs, usecs = rows[-1][1:].split(")")[0].split(".")
            t_rt_ns = int(secs) * 1_000_000_000 + int(usecs) * 1000
            mono = t_rt_ns - (last["t_utc_ns"] - last["t_mono_ns"])
            res["can_log_lines"] = len(rows)
            res["can_log_lost_ms"] = (kill_ns - mono) / 1e6
    return res


def main():
    work, kernel_dir, neat_rt, rounds, sync_ms, slack_ms, out, accel = sys.argv[1:9]
    expect_fail = len(sys.argv) > 9 and sys.argv[9] != ""
    rounds, sync_ms, slack_ms = int(rounds), int(sync_ms), int(slack_ms)
    acc = (["-accel", "kvm", "-cpu", "host"] if accel == "kvm"
           else ["-accel", "tcg,thread=multi", "-cpu", "max"])
    results = []
    for n in range(1, rounds + 1):
        res = one_round(n, work, kernel_dir, neat_rt, acc)
        results.append(res)
        print("power-cut: round", json.dumps(res), flush=True)
    lost = [r["lost_ms"] for r in results]
    bound = sync_ms + slack_ms
    within = all(r["ticks_contiguous"] for r in results) and max(lost) <= bound
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                if line.startswith("model name")), "")
    summary = {
        "what": "power cut: SIGKILL of a QEMU guest (its page cache lost) while `neat-rt run` "
                "records to an ext4 virtio disk; lost_ms = kill moment - wake-up of the last tick "
                "recovered after journal replay, in guest CLOCK_MONOTONIC",
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "host": {"cpu": cpu, "cpus": os.cpu_count(), "kernel": platform.release(),
                 "load_avg_1m_at_end": round(os.getloadavg()[0], 2)},
        "guest": {"kernel_package": open(os.path.join(kernel_dir, "package")).read().strip(),
                  "accel": accel, "cpus": 2,
                  "disk": "virtio-blk, raw image, cache=writeback; ext4 defaults (data=ordered, commit=5)"},
        "control_period_ms": 50, "drain_period_ms": 20, "sync_period_ms": sync_ms,
        "bound_ms": bound,
        "lost_ms_min": min(lost), "lost_ms_median": statistics.median(lost),
        "lost_ms_max": max(lost), "within_bound": within, "rounds": results,
    }
    with open(out, "w") as f:
        f.write(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if k != "rounds"}, indent=2))
    ok = within != expect_fail
    print(f"power-cut: {'PASS' if ok else 'FAIL'}: lost {min(lost):.1f} / "
          f"{statistics.median(lost):.1f} / {max(lost):.1f} ms (min / median / max of {rounds}) "
          f"against a bound of {bound} ms (sync period {sync_ms} ms + {slack_ms} ms)"
          + (" [expected to exceed it]" if expect_fail else ""))
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
