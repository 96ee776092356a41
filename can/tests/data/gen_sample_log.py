#!/usr/bin/env python3
"""Builds candump_sample.log: 20 actuation + 20 speed frames from the
independent reference in gen_vectors.py, written as a candump log, then run
through can-utils (log2asc, asc2log) so the committed file is can-utils'
own `candump -l` spelling (asc2log appends the candump -x direction field)."""
import subprocess, tempfile, os, sys
sys.path.insert(0, os.path.dirname(__file__))
import importlib.util
spec = importlib.util.spec_from_file_location("v", os.path.join(os.path.dirname(__file__), "gen_vectors.py"))
src = open(spec.origin).read().split('print("# crc8')[0]
ns = {}
exec(src, ns)
lines = []
t = 1_700_000_000_000_000
for i in range(20):
    t += 50_000
    act = [(12, 4, 2, 1), (16, 16, i / 40 - 0.25, 0.0001), (32, 16, 0.3, 0.0001), (48, 16, 0.0, 0.0001)]
    lines.append(f"({t // 1_000_000}.{t % 1_000_000:06d}) vcan0 {ns['frame'](0x120, 0x4E43, i % 16, act)}")
    vsp = [(16, 16, i * 0.5, 0.01), (32, 16, -0.01, 0.0001)]
    lines.append(f"({t // 1_000_000}.{(t + 7) % 1_000_000:06d}) vcan0 {ns['frame'](0x0B0, 0x4E42, i % 16, vsp)}")
with tempfile.TemporaryDirectory() as d:
    open(f"{d}/a.log", "w").write("\n".join(lines) + "\n")
    subprocess.run(["log2asc", "-I", f"{d}/a.log", "-O", f"{d}/a.asc", "vcan0"], check=True)
    subprocess.run(["asc2log", "-I", f"{d}/a.asc", "-O", f"{d}/b.log"], check=True, stderr=subprocess.DEVNULL)
    sys.stdout.write(open(f"{d}/b.log").read())
