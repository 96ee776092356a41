#!/usr/bin/env python3
"""What onnxruntime computes for the field: torch.onnx exports of the
independent reference's field (export/reference/neat_reference.py) that return
only the final attention iteration's outputs, in four variants (all three
outputs or occupancy + offsets only; dynamic or static query count). For each:
the operators left in onnxruntime's optimised graph, the multiply-accumulates
of its convolutions at the query count, the largest difference from PyTorch
eager, and the time per run at one thread (min / p50 / max).

    neat-rt export --seed 1 --out /tmp/m --save-weights /tmp/seed1.safetensors
    python3 benches/field_peer_graphs.py --weights /tmp/seed1.safetensors [--runs 15]

Needs torch, torchvision, onnx and onnxruntime (pip).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "export" / "reference"))
import neat_reference as ref  # noqa: E402


class FinalIteration(torch.nn.Module):
    """The field returning the final iteration's outputs named in `outs`."""

    def __init__(self, dec: ref.NeatDecoder, cfg: ref.NeatRefConfig, outs: list[str]) -> None:
        super().__init__()
        self.dec, self.cfg, self.outs = dec, cfg, outs

    def forward(self, features, target_point, queries):
        occ, off, att = ref.decode(self.dec, self.cfg, queries, target_point.clone(), features)
        by_name = {"occupancy": occ[-1], "offsets": off[-1], "attention": att[-1]}
        return tuple(by_name[k] for k in self.outs)


def conv_macs(model: onnx.ModelProto, queries: int) -> int:
    """Multiply-accumulates of the 1x1 convolutions (and MatMuls with a constant
    operand) of an optimised graph at `queries` points."""
    inits = {i.name: numpy_helper.to_array(i).shape for i in model.graph.initializer}
    macs = 0
    for node in model.graph.node:
        if node.op_type in ("Conv", "FusedConv") and node.input[1] in inits:
            w = inits[node.input[1]]
            macs += int(np.prod(w)) * queries
        elif node.op_type in ("MatMul", "FusedMatMul", "Gemm"):
            for name in node.input[:2]:
                if name in inits:
                    macs += int(np.prod(inits[name])) * queries
    return macs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, required=True, help="safetensors of `neat-rt export --save-weights`")
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--attention-iters", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = ref.NeatRefConfig(attention_iters=args.attention_iters)
    enc, dec = ref.build(cfg)
    ref.load_safetensors(enc, dec, args.weights)
    gen = torch.Generator().manual_seed(0)
    feats = torch.randn(1, cfg.num_tokens, cfg.n_embd, generator=gen) * 0.5
    target = torch.tensor([[3.0, -20.0]])
    queries = torch.cat((ref.plan_grid(cfg), ref.light_grid(cfg)), dim=1)
    n_q = queries.shape[1]
    feed = {"features": feats.numpy(), "target_point": target.numpy(), "queries": queries.numpy()}
    print(f"queries {n_q}, attention iterations {cfg.attention_iters}, onnxruntime {ort.__version__}, torch {torch.__version__}")
    with tempfile.TemporaryDirectory() as tmp:
        for outs in (["occupancy", "offsets", "attention"], ["occupancy", "offsets"]):
            for dynamic in (True, False):
                name = f"{'+'.join(outs)}, {'dynamic' if dynamic else 'static'} Q"
                path = Path(tmp) / "field.onnx"
                module = FinalIteration(dec, cfg, outs).eval()
                with torch.no_grad():
                    torch.onnx.export(module, (feats, target, queries), str(path),
                                      input_names=list(feed), output_names=outs, opset_version=17, dynamo=False,
                                      dynamic_axes={"queries": {1: "Q"}} if dynamic else None)
                    expect = module.eval()(feats, target, queries)
                so = ort.SessionOptions()
                so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
                so.log_severity_level = 3  # no notice about the serialised optimised graph
                so.optimized_model_filepath = str(path) + ".opt"
                sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
                got = sess.run(None, feed)
                err = max(float(np.abs(g - e.numpy()).max()) for g, e in zip(got, expect))
                times = []
                for _ in range(args.runs):
                    t0 = time.perf_counter()
                    sess.run(None, feed)
                    times.append((time.perf_counter() - t0) * 1e3)
                opt = onnx.load(str(path) + ".opt")
                ops: dict[str, int] = {}
                for node in opt.graph.node:
                    ops[node.op_type] = ops.get(node.op_type, 0) + 1
                top = ", ".join(f"{k} {v}" for k, v in sorted(ops.items(), key=lambda kv: -kv[1])[:6])
                print(f"{name}: {conv_macs(opt, n_q) / 1e9:.2f} GMAC, max err {err:.1e}, "
                      f"{min(times):.1f} / {statistics.median(times):.1f} / {max(times):.1f} ms; ops: {top}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
