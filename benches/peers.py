#!/usr/bin/env python3
"""Peer timings for NEAT per frame: PyTorch eager and onnxruntime, same weights,
same inputs, same thread counts as `neat-rt bench`.

A frame is the encoder (3 camera crops + speed -> 192 tokens) plus the field on
the official 517 queries (5 plan + 512 light) with the recurrent attention loop
(`--attention-iters`, default 2). The onnxruntime peer runs a torch.onnx export
of the independent reference (export/reference/neat_reference.py) loaded with
the same weights: encoder.onnx and field.onnx with the neat-rt I/O contract
names, written to `--onnx-dir` so tract can be timed on the very same graphs.

Weights: `--weights W.safetensors` (what `neat-rt export --seed N --save-weights W`
writes) or, without the exporter, `--dev-seed N` (Python-side recipe).

    python3 benches/peers.py --weights W.safetensors --frames 100 --threads 1 2 \
        --json benches/results/peers.json [--neat-rt-model DIR]

With `--neat-rt-model DIR` it also runs `neat-rt bench --model DIR --frames N
--threads T --json` (`--neat-rt-bin`, default `cargo run --release --`) and prints the
ratio table (ours / peer). More, in the same run:

* `--neat-rt-naive-model DIR`: a `--field-form naive` export of the same weights, timed
  in the same `neat-rt bench` process interleaved frame by frame (`--baseline-model`), and
  the field ratio naive / factored per thread count;
* `--cyclictest`: the jitter anchor (Debian rt-tests `cyclictest -m -p80 -i<period>
  -l<periods> -a0 -t1 -q -h20000`), idle and with the real network running on the other core
  (`neat-rt bench --load-seconds`), against `neat-rt bench`'s own control loop
  (`PeriodicTimer`, SCHED_FIFO, same period, same core, same load); ratio ours / cyclictest.

Nothing here asserts a time; it measures and reports. Machine load (`/proc/loadavg`)
is recorded before and after every timed part.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "export" / "reference"))
import neat_reference as ref  # noqa: E402


class _Field(torch.nn.Module):
    """features, target_point [1,2] m, queries [1,Q,3] -> final-iteration outputs."""

    def __init__(self, dec: ref.NeatDecoder, cfg: ref.NeatRefConfig) -> None:
        super().__init__()
        self.dec, self.cfg = dec, cfg

    def forward(self, features, target_point, queries):
        occ, off, att = ref.decode(self.dec, self.cfg, queries, target_point.clone(), features)
        return occ[-1], off[-1], att[-1]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def summary_ms(samples_s: list[float]) -> dict:
    ms = sorted(s * 1e3 for s in samples_s)
    return {"min": ms[0], "p50": statistics.median(ms), "max": ms[-1], "mean": statistics.fmean(ms), "n": len(ms)}


def export_onnx(enc, field, inputs: dict, out_dir: Path) -> tuple[Path, Path]:
    """torch.onnx export of both graphs (TorchScript exporter, opset 17)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    enc_path, field_path = out_dir / "encoder.onnx", out_dir / "field.onnx"
    with torch.no_grad():
        feats = enc(inputs["images"], inputs["velocity"])
        torch.onnx.export(enc, (inputs["images"], inputs["velocity"]), str(enc_path),
                          input_names=["images", "velocity"], output_names=["features"],
                          opset_version=17, dynamo=False)
        torch.onnx.export(field, (feats, inputs["target_point"], inputs["queries"]), str(field_path),
                          input_names=["features", "target_point", "queries"],
                          output_names=["occupancy", "offsets", "attention"],
                          dynamic_axes={"queries": {1: "Q"}, "occupancy": {2: "Q"},
                                        "offsets": {2: "Q"}, "attention": {2: "Q"}},
                          opset_version=17, dynamo=False)
    return enc_path, field_path


def time_torch(enc, field, inputs, threads: int, frames: int, warmup: int) -> dict:
    torch.set_num_threads(threads)
    enc_s, field_s, frame_s = [], [], []
    with torch.inference_mode():
        for i in range(warmup + frames):
            t0 = time.perf_counter()
            feats = enc(inputs["images"], inputs["velocity"])
            t1 = time.perf_counter()
            field(feats, inputs["target_point"], inputs["queries"])
            t2 = time.perf_counter()
            if i >= warmup:
                enc_s.append(t1 - t0), field_s.append(t2 - t1), frame_s.append(t2 - t0)
    return {"encoder_ms": summary_ms(enc_s), "field_ms": summary_ms(field_s), "frame_ms": summary_ms(frame_s)}


def time_ort(enc_path, field_path, inputs, threads: int, frames: int, warmup: int, expect=None) -> dict:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    enc_sess = ort.InferenceSession(str(enc_path), so, providers=["CPUExecutionProvider"])
    field_sess = ort.InferenceSession(str(field_path), so, providers=["CPUExecutionProvider"])
    feed_e = {"images": inputs["images"].numpy(), "velocity": inputs["velocity"].numpy()}
    tp, q = inputs["target_point"].numpy(), inputs["queries"].numpy()
    enc_s, field_s, frame_s = [], [], []
    out = None
    for i in range(warmup + frames):
        t0 = time.perf_counter()
        (feats,) = enc_sess.run(None, feed_e)
        t1 = time.perf_counter()
        out = field_sess.run(None, {"features": feats, "target_point": tp, "queries": q})
        t2 = time.perf_counter()
        if i >= warmup:
            enc_s.append(t1 - t0), field_s.append(t2 - t1), frame_s.append(t2 - t0)
    res = {"encoder_ms": summary_ms(enc_s), "field_ms": summary_ms(field_s), "frame_ms": summary_ms(frame_s)}
    if expect is not None:  # the exported graphs must compute what eager computes
        res["max_abs_diff_vs_torch"] = {
            "features": float(np.abs(feats - expect["features"]).max()),
            "occupancy": float(np.abs(out[0] - expect["occupancy"]).max()),
            "offsets": float(np.abs(out[1] - expect["offsets"]).max()),
            "attention": float(np.abs(out[2] - expect["attention"]).max()),
        }
    return res


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


NEAT_RT = ["cargo", "run", "--release", "--quiet", "--"]


def run_neat_rt(model: Path, frames: int, threads: int, extra: list[str] | None = None) -> dict | None:
    cmd = NEAT_RT + ["bench", "--model", str(model), "--frames", str(frames), "--threads", str(threads),
                     "--json"] + (extra if extra is not None else ["--periods", "0", "--control-steps", "0"])
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        print(f"neat-rt bench unavailable ({' '.join(cmd)}): {getattr(e, 'stderr', e)}"[:800], file=sys.stderr)
        return None
    for line in reversed(p.stdout.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    print("neat-rt bench printed no JSON object", file=sys.stderr)
    return None


HIST_LIMIT_US = 20000
"""cyclictest `-h` range; latencies beyond it are counted as overflows."""


def cpu_interrupts(cpu: int) -> dict[str, int]:
    """Interrupt counts of `cpu` per /proc/interrupts row (LOC, RES, CAL, TLB, ...)."""
    try:
        lines = Path("/proc/interrupts").read_text().splitlines()
    except OSError:
        return {}
    cols = lines[0].split()
    if f"CPU{cpu}" not in cols:
        return {}
    col = cols.index(f"CPU{cpu}")
    out = {}
    for line in lines[1:]:
        f = line.split()
        if len(f) > col + 1 and f[col + 1].isdigit():
            out[f[0].rstrip(":")] = int(f[col + 1])
    return out


def interrupt_delta(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    return {k: v - a.get(k, 0) for k, v in b.items() if v - a.get(k, 0) > 0}


def cyclictest(periods: int, period_us: int, cpu: int) -> dict | None:
    """One cyclictest thread, SCHED_FIFO 80, mlockall, pinned, with its 1 us histogram; us.

    `control_cpu_interrupts` is counted around the whole process (start and exit included).
    """
    cmd = ["cyclictest", "-m", "-p", "80", "-i", str(period_us), "-l", str(periods), "-a", str(cpu),
           "-t", "1", "-q", "-h", str(HIST_LIMIT_US)]
    irq0 = cpu_interrupts(cpu)
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, check=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as e:
        print(f"cyclictest unavailable ({' '.join(cmd)}): {getattr(e, 'stderr', e)}"[:400], file=sys.stderr)
        return None
    irq = interrupt_delta(irq0, cpu_interrupts(cpu))
    hist, summary = [], {}
    for line in p.stdout.splitlines():
        f = line.split()
        if len(f) == 2 and f[0].isdigit() and f[1].isdigit():
            if int(f[1]) > 0:
                hist.append([int(f[0]), int(f[1])])
        elif line.startswith("# ") and ":" in line:
            k, _, v = line[2:].partition(":")
            summary[k.strip()] = v.strip()
    try:
        mn, avg, mx = (int(summary[k]) for k in ("Min Latencies", "Avg Latencies", "Max Latencies"))
        overflows = int(summary.get("Histogram Overflows", "0"))
    except (KeyError, ValueError):
        print(f"cyclictest output not understood: {p.stdout[:400]}", file=sys.stderr)
        return None
    if overflows:
        hist.append([mx, overflows])  # beyond the histogram: counted at the max (upper bound)
    return {"cmd": " ".join(cmd), "min_us": mn, "avg_us": avg, "max_us": mx, "periods": periods,
            "period_us": period_us, "histogram_us": hist, "control_cpu_interrupts": irq}


def sign_test_p(higher: int, n: int) -> float:
    """Two-sided exact sign test: chance of a split at least this uneven when each
    chunk's higher max is a coin flip (no systematic difference between the loops)."""
    if n == 0:
        return 1.0
    tail = min(higher, n - higher)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(tail + 1)) / 2 ** n)


def pooled(hists: list[list[list[int]]]) -> dict:
    """min / p50 / p99 / p99.9 / max (nearest rank, 1 us buckets) of pooled histograms."""
    counts: dict[int, int] = {}
    for h in hists:
        for b, n in h:
            counts[b] = counts.get(b, 0) + n
    total = sum(counts.values())
    keys = sorted(counts)
    if not total:
        return {}
    def rank(q: float) -> int:
        target = max(1, int(np.ceil(q * total)))
        acc = 0
        for k in keys:
            acc += counts[k]
            if acc >= target:
                return k
        return keys[-1]
    return {"periods": total, "min": keys[0], "p50": rank(0.5), "p99": rank(0.99), "p999": rank(0.999),
            "max": keys[-1]}


def with_model_load(model: Path, load_cpu: int, seconds: float, fn):
    """Runs `fn()` while `neat-rt bench --load-seconds` keeps the network busy on `load_cpu`."""
    cmd = NEAT_RT + ["bench", "--model", str(model), "--threads", "1", "--load-cpu", str(load_cpu),
                     "--load-seconds", str(seconds)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in p.stderr:  # plans built and load thread started
        if "load running" in line:
            break
    else:
        p.wait()
        print(f"load did not start: {' '.join(cmd)}", file=sys.stderr)
        return None, None
    time.sleep(1.0)
    res = fn()
    out, _ = p.communicate()
    load = None
    for line in reversed(out.splitlines()):
        if line.strip().startswith("{"):
            load = json.loads(line)
            break
    return res, load


def jitter(args) -> dict:
    """Control-loop wake-up latency vs cyclictest, idle and with the model on the other core.

    The periods are split into `--jitter-chunks` chunks and the four measurements
    (ours idle, cyclictest idle, ours loaded, cyclictest loaded) alternate chunk by
    chunk, so that all four see the same background load on a shared machine.
    Aggregates: max = max over chunks, p50 = median of the chunk p50s (cyclictest:
    of the chunk averages), p99.9 = max of the chunk p99.9s.
    """
    n = max(1, args.jitter_chunks)
    per = max(1, args.periods // n)
    res: dict = {"period_us": args.period_us, "periods": per * n, "chunks": n, "control_cpu": 0,
                 "load_cpu": 1, "chunk_results": []}
    if args.control_steps > 0:
        la = loadavg()
        steps = run_neat_rt(args.neat_rt_model, 1, 1, ["--periods", "0", "--control-steps",
                                                       str(args.control_steps), "--control-cpu", "0"])
        res["control_steps"] = steps.get("control_steps") if steps else None
        res["control_steps_loadavg"] = [la, loadavg()]
    common = ["--periods", str(per), "--period-us", str(args.period_us), "--control-cpu", "0",
              "--load-cpu", "1", "--control-steps", "0", "--warmup", "0"]
    secs = per * args.period_us / 1e6 + 3.0
    for c in range(n):
        chunk: dict = {"loadavg_start": loadavg()}
        ours = run_neat_rt(args.neat_rt_model, 1, 1, common + ["--load", "none"])
        chunk["neat_rt_none"] = ours.get("control_loop") if ours else None
        chunk["cyclictest_none"] = cyclictest(per, args.period_us, 0)
        extra = common + ["--load", "model"]
        if c == n - 1 and args.png:
            extra += ["--png", str(args.png)]
        ours = run_neat_rt(args.neat_rt_model, 1, 1, extra)
        chunk["neat_rt_model"] = ours.get("control_loop") if ours else None
        ct, load = with_model_load(args.neat_rt_model, 1, secs, lambda: cyclictest(per, args.period_us, 0))
        chunk["cyclictest_model"], chunk["cyclictest_model_load"] = ct, load
        chunk["loadavg_end"] = loadavg()
        res["chunk_results"].append(chunk)
        print(f"jitter chunk {c + 1}/{n}: ours idle max "
              f"{(chunk['neat_rt_none'] or {}).get('wakeup_us', {}).get('max')} us, cyclictest idle max "
              f"{(chunk['cyclictest_none'] or {}).get('max_us')} us, ours loaded max "
              f"{(chunk['neat_rt_model'] or {}).get('wakeup_us', {}).get('max')} us, cyclictest loaded max "
              f"{(ct or {}).get('max_us')} us", flush=True)
    rows = []
    for load in ("none", "model"):
        ours = [ch[f"neat_rt_{load}"] for ch in res["chunk_results"] if ch.get(f"neat_rt_{load}")]
        cts = [ch[f"cyclictest_{load}"] for ch in res["chunk_results"] if ch.get(f"cyclictest_{load}")]
        if not ours or not cts:
            continue
        o_max = max(o["wakeup_us"]["max"] for o in ours)
        c_max = max(c["max_us"] for c in cts)
        # Pooled 1 us histograms: exact percentiles over all chunks for both.
        o_pool = pooled([o.get("wakeup_histogram_us", []) for o in ours])
        c_pool = pooled([c.get("histogram_us", []) for c in cts])
        chunk_ratios = [o["wakeup_us"]["max"] / max(c["max_us"], 1) for o, c in zip(ours, cts)]
        ours_higher = sum(r > 1 for r in chunk_ratios)
        irq = lambda runs: {k: sum(r.get("control_cpu_interrupts", {}).get(k, 0) for r in runs)  # noqa: E731
                            for k in ("LOC", "RES", "CAL", "TLB")}
        rows.append({"load": load, "ours_max_us": o_max, "cyclictest_max_us": c_max,
                     "ratio_max": o_max / max(c_max, 1),
                     "ours_pooled_us": o_pool, "cyclictest_pooled_us": c_pool,
                     "ratio_p999": (o_pool.get("p999", 0) / max(c_pool.get("p999", 1), 1)) if c_pool else None,
                     "ratio_p99": (o_pool.get("p99", 0) / max(c_pool.get("p99", 1), 1)) if c_pool else None,
                     "chunk_max_ratios": chunk_ratios,
                     "chunk_max_ratio_median": statistics.median(chunk_ratios),
                     # Chunks alternate, so each pair saw the same machine state: how often
                     # our max was the higher one, and whether that split could be chance.
                     "chunks_ours_max_higher": ours_higher,
                     "chunk_sign_test_p": sign_test_p(ours_higher, len(chunk_ratios)),
                     "ours_control_cpu_interrupts": irq(ours),
                     "cyclictest_control_cpu_interrupts": irq(cts),
                     "ours_min_us": min(o["wakeup_us"]["min"] for o in ours),
                     "ours_p50_us": statistics.median(o["wakeup_us"]["p50"] for o in ours),
                     "ours_p999_us": max(o["wakeup_us"]["p999"] for o in ours),
                     "cyclictest_min_us": min(c["min_us"] for c in cts),
                     "cyclictest_avg_us": statistics.median(c["avg_us"] for c in cts),
                     "ours_overruns": sum(o["overruns"] for o in ours),
                     "ours_allocations": sum(o["allocations_total"] for o in ours),
                     "ours_steal_ms": sum(o.get("steal_ms") or 0.0 for o in ours),
                     "load_frames": sum(o["load"]["frames"] for o in ours)})
    res["ratios"] = rows
    return res


def print_jitter(j: dict) -> None:
    print(f"\nwake-up latency, {j['periods']} periods of {j['period_us']} us per kind in {j['chunks']} "
          "alternating chunks (us; p99/p99.9 from pooled 1 us histograms)")
    print("| load | ours max | cyclictest max | max ratio | median chunk max ratio | chunks ours higher "
          "(sign test p) | ours p99.9 | cyclictest p99.9 | p99.9 ratio | ours p99 | cyclictest p99 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in j["ratios"]:
        o, c = r["ours_pooled_us"], r["cyclictest_pooled_us"]
        print(f"| {r['load']} | {r['ours_max_us']:.1f} | {r['cyclictest_max_us']} | {r['ratio_max']:.2f} | "
              f"{r['chunk_max_ratio_median']:.2f} | {r['chunks_ours_max_higher']}/{len(r['chunk_max_ratios'])} "
              f"({r['chunk_sign_test_p']:.2f}) | {o.get('p999')} | {c.get('p999')} | "
              f"{r['ratio_p999'] or float('nan'):.2f} | {o.get('p99')} | {c.get('p99')} |")


def machine() -> dict:
    """The machine block of a results file (the load average at its start)."""
    return {"cpu_model": cpu_model(), "logical_cpus": os.cpu_count(), "platform": platform.platform(),
            "kernel": platform.release(), "loadavg_start": loadavg()}


def write_json(result: dict, path: Path | None) -> None:
    text = json.dumps(result, indent=1)
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text + "\n")
        os.replace(tmp, path)
    else:
        print(text)


def jitter_only(args) -> int:
    """`--jitter-only`: the wake-up comparison alone, with the machine block."""
    if not (args.cyclictest and args.neat_rt_model):
        print("--jitter-only needs --cyclictest and --neat-rt-model", file=sys.stderr)
        return 2
    result = {"machine": machine(), "jitter": jitter(args)}
    print_jitter(result["jitter"])
    result["machine"]["loadavg_end"] = loadavg()
    write_json(result, args.json)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()  # one of them, unless --jitter-only
    g.add_argument("--weights", type=Path)
    g.add_argument("--dev-seed", type=int)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--attention-iters", type=int, default=2)
    ap.add_argument("--inputs", type=Path, default=ROOT / "tests/fixtures/inputs.json")
    ap.add_argument("--onnx-dir", type=Path, default=Path("/tmp/neat-peers-onnx"))
    ap.add_argument("--json", type=Path, help="write the results here (atomically)")
    ap.add_argument("--neat-rt-model", type=Path, help="also run `neat-rt bench` on this model dir")
    ap.add_argument("--neat-rt-naive-model", type=Path, help="also bench this naive-field export")
    ap.add_argument("--neat-rt-bin", type=Path, help="neat-rt binary (default: cargo run --release --)")
    ap.add_argument("--cyclictest", action="store_true", help="jitter anchor (needs --neat-rt-model)")
    ap.add_argument("--periods", type=int, default=10000, help="control-loop / cyclictest periods")
    ap.add_argument("--period-us", type=int, default=1000)
    ap.add_argument("--control-steps", type=int, default=1000000)
    ap.add_argument("--jitter-chunks", type=int, default=5, help="alternating jitter chunks")
    ap.add_argument("--png", type=Path, help="wake-up histogram of the loaded control loop")
    ap.add_argument("--skip", nargs="*", default=[], choices=["torch", "onnxruntime"])
    ap.add_argument("--jitter-only", action="store_true",
                    help="only the wake-up comparison (--cyclictest, --neat-rt-model), e.g. at the "
                         "product's control period")
    args = ap.parse_args()
    if args.neat_rt_bin:
        NEAT_RT[:] = [str(args.neat_rt_bin.resolve())]
    if args.jitter_only:
        return jitter_only(args)
    if not (args.weights or args.dev_seed is not None):
        ap.error("one of the arguments --weights --dev-seed is required")

    cfg = ref.NeatRefConfig(attention_iters=args.attention_iters)
    enc, dec = ref.build(cfg)
    if args.weights:
        ref.load_safetensors(enc, dec, args.weights)
    else:
        ref.dev_init(enc, dec, args.dev_seed)
    field = _Field(dec, cfg).eval()
    spec = json.loads(args.inputs.read_text())
    crops = ref.load_crops([args.inputs.parent / p for p in spec["images"]], cfg)
    inputs = {
        "images": torch.from_numpy(crops).float()[None],
        "velocity": torch.tensor([spec["velocity_mps"]], dtype=torch.float32),
        "target_point": torch.tensor([spec["target_point_m"]], dtype=torch.float32),
        "queries": torch.cat((ref.plan_grid(cfg), ref.light_grid(cfg)), dim=1),
    }
    with torch.no_grad():
        feats = enc(inputs["images"], inputs["velocity"])
        occ, off, att = field(feats, inputs["target_point"], inputs["queries"])
    expect = {"features": feats.numpy(), "occupancy": occ.numpy(), "offsets": off.numpy(), "attention": att.numpy()}

    result = {
        "machine": machine(),
        "versions": {"torch": torch.__version__, "python": platform.python_version()},
        "frames": args.frames, "warmup": args.warmup, "attention_iters": args.attention_iters,
        "queries": int(inputs["queries"].shape[1]),
        "weights": str(args.weights) if args.weights else f"dev-seed {args.dev_seed}",
        "peers": {},
    }
    enc_path = field_path = None
    if "onnxruntime" not in args.skip:
        import onnxruntime

        result["versions"]["onnxruntime"] = onnxruntime.__version__
        enc_path, field_path = export_onnx(enc, field, inputs, args.onnx_dir)
        result["onnx"] = {"encoder": str(enc_path), "field": str(field_path)}
    for threads in args.threads:
        if "torch" not in args.skip:
            r = time_torch(enc, field, inputs, threads, args.frames, args.warmup)
            result["peers"].setdefault("pytorch_eager", {})[str(threads)] = r
            print(f"pytorch eager  T={threads}: frame p50 {r['frame_ms']['p50']:.1f} ms "
                  f"(encoder {r['encoder_ms']['p50']:.1f}, field {r['field_ms']['p50']:.1f})", flush=True)
        if enc_path is not None:
            r = time_ort(enc_path, field_path, inputs, threads, args.frames, args.warmup, expect)
            result["peers"].setdefault("onnxruntime", {})[str(threads)] = r
            print(f"onnxruntime    T={threads}: frame p50 {r['frame_ms']['p50']:.1f} ms "
                  f"(encoder {r['encoder_ms']['p50']:.1f}, field {r['field_ms']['p50']:.1f}); "
                  f"max|diff| vs eager {r['max_abs_diff_vs_torch']}", flush=True)
        if args.neat_rt_model:
            extra = ["--periods", "0", "--control-steps", "0"]
            if args.neat_rt_naive_model:  # timed interleaved, frame by frame, in the same process
                extra += ["--baseline-model", str(args.neat_rt_naive_model)]
            ours = run_neat_rt(args.neat_rt_model, args.frames, threads, extra)
            if ours is not None:
                result["peers"].setdefault("neat_rt", {})[str(threads)] = ours
                print(f"neat-rt        T={threads}: frame p50 {ours['frame_ms']['p50']:.1f} ms "
                      f"(encoder {ours['encoder_ms']['p50']:.1f}, field {ours['field_ms']['p50']:.1f})", flush=True)
                if ours.get("baseline"):
                    print(f"neat-rt naive  T={threads}: field p50 {ours['baseline']['field_ms']['p50']:.1f} ms "
                          f"(interleaved)", flush=True)

    if "neat_rt" in result["peers"]:
        rows = []
        for threads in args.threads:
            ours = result["peers"]["neat_rt"].get(str(threads))
            if not ours:
                continue
            for peer in ("onnxruntime", "pytorch_eager"):
                p = result["peers"].get(peer, {}).get(str(threads))
                if not p:
                    continue
                for stage in ("encoder_ms", "field_ms", "frame_ms"):
                    if stage in ours and "p50" in ours[stage]:
                        rows.append((threads, peer, stage, ours[stage]["p50"], p[stage]["p50"],
                                     ours[stage]["max"], p[stage]["max"], ours[stage]["min"], p[stage]["min"]))
        result["ratios"] = [
            {"threads": t, "peer": pe, "stage": st, "ours_p50": a, "peer_p50": b, "ratio_p50": a / b,
             "ours_max": c, "peer_max": d, "ratio_max": c / d, "ours_min": e, "peer_min": f, "ratio_min": e / f}
            for t, pe, st, a, b, c, d, e, f in rows
        ]
        print("\n| threads | peer | stage | ours p50 ms | peer p50 ms | ours/peer min | ours/peer p50 | ours/peer max |")
        print("|---|---|---|---|---|---|---|---|")
        for r in result["ratios"]:
            print(f"| {r['threads']} | {r['peer']} | {r['stage']} | {r['ours_p50']:.1f} | "
                  f"{r['peer_p50']:.1f} | {r['ratio_min']:.2f} | {r['ratio_p50']:.2f} | {r['ratio_max']:.2f} |")

    fact = result["peers"].get("neat_rt", {})
    field_rows = []
    for t in args.threads:
        a = fact.get(str(t))
        b = a.get("baseline") if a else None
        if a and b:
            field_rows.append({"threads": t, "naive_p50_ms": b["field_ms"]["p50"],
                               "factored_p50_ms": a["field_ms"]["p50"],
                               "naive_over_factored_p50": b["field_ratio_p50"],
                               "naive_over_factored_min": b["field_ratio_min"]})
    if field_rows:
        result["field_forms"] = field_rows
        print("\n| threads | naive field p50 ms | factored field p50 ms | naive / factored p50 | min |")
        print("|---|---|---|---|---|")
        for r in field_rows:
            print(f"| {r['threads']} | {r['naive_p50_ms']:.1f} | {r['factored_p50_ms']:.1f} | "
                  f"{r['naive_over_factored_p50']:.2f}x | {r['naive_over_factored_min']:.2f}x |")

    if args.cyclictest and args.neat_rt_model:
        result["jitter"] = jitter(args)
        print_jitter(result["jitter"])
    result["machine"]["loadavg_end"] = loadavg()
    write_json(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
