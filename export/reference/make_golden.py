#!/usr/bin/env python3
"""Runs the independent PyTorch reference on the golden inputs and writes the
golden fixtures (safetensors) the Rust golden test compares against.

Weights come from one of:
  --weights W.safetensors            keys encoder.<key> / decoder.<key>
                                     (what `neat-rt export --seed N --save-weights W` writes)
  --encoder-checkpoint E.pth --decoder-checkpoint D.pth   official-style checkpoints
  --dev-random-seed N                Python-side random weights, for development only

Usage: see export/reference/make_golden.sh (the exact command for the
committed fixtures) and tests/fixtures/golden/README.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

sys.path.insert(0, str(Path(__file__).resolve().parent))
import neat_reference as ref  # noqa: E402


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_save(tensors: dict, path: Path, metadata: dict) -> None:
    """safetensors write through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().clone().contiguous() for k, v in tensors.items()}, str(tmp), metadata=metadata)
    os.replace(tmp, path)


def value_range(t: torch.Tensor) -> list[float]:
    return [float(t.min()), float(t.max())]


def max_abs_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).abs().max())



def build_loaded(cfg, args):
    """The reference network for `cfg` with the weights the arguments name."""
    enc, dec = ref.build(cfg)
    if args.weights:
        ref.load_safetensors(enc, dec, args.weights)
    elif args.encoder_checkpoint:
        ref.load_official_checkpoints(enc, dec, args.encoder_checkpoint, args.decoder_checkpoint)
    else:
        ref.dev_init(enc, dec, args.dev_random_seed)
    return enc, dec

def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--weights", type=Path)
    src.add_argument("--encoder-checkpoint", type=Path)
    src.add_argument("--dev-random-seed", type=int)
    ap.add_argument("--decoder-checkpoint", type=Path)
    ap.add_argument("--seed", type=int, required=True, help="seed label for the file names")
    ap.add_argument("--inputs", type=Path, default=Path("tests/fixtures/inputs.json"))
    ap.add_argument("--out", type=Path, default=Path("tests/fixtures/golden"))
    ap.add_argument("--iters", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--command", default="", help="command line recorded in the metadata")
    ap.add_argument("--no-f64-check", action="store_true", help="skip the float64 yardstick run")
    ap.add_argument("--allow-degenerate", action="store_true",
                    help="write fixtures even if the meaningfulness checks fail")
    args = ap.parse_args()
    torch.set_num_threads(max(1, os.cpu_count() or 1))

    inputs = json.loads(args.inputs.read_text())
    base = args.inputs.parent
    velocity = float(inputs["velocity_mps"])
    target = tuple(float(v) for v in inputs["target_point_m"])
    cfg0 = ref.NeatRefConfig()
    crops = ref.load_crops([base / p for p in inputs["images"]], cfg0)  # uint8 [S,3,256,256]
    args.out.mkdir(parents=True, exist_ok=True)

    if args.weights:
        weights_desc, weights_sha = str(args.weights.name), sha256_file(args.weights)
    elif args.encoder_checkpoint:
        if not args.decoder_checkpoint:
            ap.error("--encoder-checkpoint needs --decoder-checkpoint")
        weights_desc = f"{args.encoder_checkpoint.name} + {args.decoder_checkpoint.name}"
        weights_sha = sha256_file(args.encoder_checkpoint) + "+" + sha256_file(args.decoder_checkpoint)
    else:
        weights_desc, weights_sha = f"dev-random-seed {args.dev_random_seed} (python)", ""

    meta_common = {
        "generator": "export/reference/make_golden.py (independent PyTorch reference)",
        "torch_version": torch.__version__,
        "numpy_version": np.__version__,
        "seed": str(args.seed),
        "weights": weights_desc,
        "weights_sha256": weights_sha,
        "velocity_mps": repr(velocity),
        "target_point_m": json.dumps(list(target)),
        "command": args.command,
    }
    atomic_save({"crops": torch.from_numpy(crops)[None]}, args.out / "crops.safetensors",
                {**meta_common, "layout": "[1, S=3, 3, 256, 256] uint8 RGB, front, left, right"})

    stats = {"torch_version": torch.__version__, "seed": args.seed, "weights": weights_desc, "iters": {}}
    problems = []
    for iters in args.iters:
        cfg = ref.NeatRefConfig(attention_iters=iters)
        enc, dec = build_loaded(cfg, args)
        r = ref.run_frame(enc, dec, cfg, crops, velocity, target, plan_passes=(1, 2))

        # The separate official decodes (plan grid alone, light grid alone) must
        # agree with the one joint decode the runtime does on 517 queries.
        plan_len = cfg.plan_points ** 2 * cfg.tot_len
        occ_light = r["occupancy"][:, :, plan_len:]
        joint_red = int((occ_light.argmax(dim=1) == cfg.red_light_class).sum())
        assert joint_red == r["red_light_count"], (joint_red, r["red_light_count"])

        tensors = {
            "features": r["features"],
            "queries": r["queries"],
            "target_point": torch.tensor([list(target)], dtype=torch.float32),
            "velocity": torch.tensor([velocity], dtype=torch.float32),
            "occupancy": r["occupancy"],
            "offsets": r["offsets"],
            "attention": r["attention"],
            "plan_means_pass1": r["plan_means_pass1"],
            "waypoints": r["waypoints_pass1"],
            "plan_means_pass2": r["plan_means_pass2"],
            "waypoints_pass2": r["waypoints_pass2"],
            "red_light_count": torch.tensor([r["red_light_count"]], dtype=torch.int64),
            "plan_len": torch.tensor([plan_len], dtype=torch.int64),
        }
        # Margin of the red-light decision per light query: |logit_red - best other logit|.
        # Below the golden tolerance, an implementation within tolerance may flip that query.
        red_logit = occ_light[0, cfg.red_light_class]
        others = torch.cat((occ_light[0, : cfg.red_light_class], occ_light[0, cfg.red_light_class + 1 :]))
        red_margin = (red_logit - others.max(0).values).abs()
        tensors["red_light_min_margin"] = red_margin.min().reshape(1)
        att = r["attention"][0]  # [T, P]
        n_tok = att.shape[0]
        s = {
            "red_light_count": r["red_light_count"],
            "light_queries": int(r["queries"].shape[1] - plan_len),
            "features_range": value_range(r["features"]),
            "occupancy_range": value_range(r["occupancy"]),
            "offsets_range": value_range(r["offsets"]),
            "offsets_abs_mean": float(r["offsets"].abs().mean()),
            "attention_range": value_range(att),
            "attention_max_dev_from_uniform": float((att - 1.0 / n_tok).abs().max()),
            "attention_entropy_mean_nats": float(-(att * att.clamp_min(1e-30).log()).sum(0).mean()),
            "attention_entropy_uniform_nats": float(np.log(n_tok)),
            "waypoints_m": r["waypoints_pass1"].tolist(),
            "waypoints_pass2_m": r["waypoints_pass2"].tolist(),
            "red_light_decision_min_margin": float(red_margin.min()),
            "red_light_queries_margin_below_1e-4": int((red_margin < 1e-4).sum()),
            "occupancy_argmax_histogram_light": torch.bincount(
                occ_light.argmax(dim=1).reshape(-1), minlength=cfg.num_class).tolist(),
        }
        if iters > 1:
            s["offsets_change_vs_previous_iteration"] = max_abs_diff(
                r["offsets_iters"][-1], r["offsets_iters"][-2])
            s["attention_change_vs_previous_iteration"] = max_abs_diff(
                r["attention_iters"][-1], r["attention_iters"][-2])

        if not args.no_f64_check:
            enc64, dec64 = enc.double(), dec.double()
            r64 = ref.run_frame(enc64, dec64, cfg, crops, velocity, target, plan_passes=(1, 2),
                                dtype=torch.float64)
            s["f32_vs_f64_max_abs_diff"] = {
                k: max_abs_diff(r[k], r64[k])
                for k in ("features", "occupancy", "offsets", "attention",
                          "waypoints_pass1", "waypoints_pass2")
            }
            s["f32_vs_f64_red_light_count"] = [r["red_light_count"], r64["red_light_count"]]
            enc.float(), dec.float()

        # Meaningfulness of the fixture.
        if not 0 < r["red_light_count"] < s["light_queries"]:
            problems.append(f"iters {iters}: red-light count {r['red_light_count']} is not strictly "
                            f"between 0 and {s['light_queries']}")
        if s["attention_max_dev_from_uniform"] < 1e-3:
            problems.append(f"iters {iters}: attention is (nearly) uniform")
        if s["offsets_abs_mean"] < 1e-3:
            problems.append(f"iters {iters}: offsets are (nearly) zero")
        stats["iters"][str(iters)] = s

        meta = {**meta_common, "attention_iters": str(iters), "plan_iters_for_waypoints": "1",
                "plan_iters_for_waypoints_pass2": "2"}
        path = args.out / f"seed{args.seed}_iters{iters}.safetensors"
        if not problems or args.allow_degenerate:
            atomic_save(tensors, path, meta)
        print(f"iters {iters}: {json.dumps(s)}", flush=True)

    # Sensitivity: the encoder output must depend on the images and the speed,
    # and the field on the target point, or the golden test would not see errors there.
    cfg = ref.NeatRefConfig(attention_iters=2)
    enc, dec = build_loaded(cfg, args)
    with torch.no_grad():
        base_r = ref.run_frame(enc, dec, cfg, crops, velocity, target, plan_passes=(1,))
        swapped = crops[[1, 0, 2]].copy()  # front and left exchanged
        sw = ref.run_frame(enc, dec, cfg, swapped, velocity, target, plan_passes=(1,))
        fast = ref.run_frame(enc, dec, cfg, crops, velocity + 5.0, target, plan_passes=(1,))
        moved = ref.run_frame(enc, dec, cfg, crops, velocity, (target[0] + 4.0, target[1]), plan_passes=(1,))
    stats["sensitivity_iters2"] = {
        "features_change_front_left_swapped": max_abs_diff(base_r["features"], sw["features"]),
        "features_change_velocity_plus_5": max_abs_diff(base_r["features"], fast["features"]),
        "offsets_change_target_x_plus_4m": max_abs_diff(base_r["offsets"], moved["offsets"]),
        "waypoints_change_target_x_plus_4m": max_abs_diff(base_r["waypoints_pass1"], moved["waypoints_pass1"]),
    }
    stats["problems"] = problems
    tmp = args.out / f"seed{args.seed}_stats.json.tmp"
    tmp.write_text(json.dumps(stats, indent=1) + "\n")
    os.replace(tmp, args.out / f"seed{args.seed}_stats.json")
    print(json.dumps(stats["sensitivity_iters2"]))
    if problems:
        print("DEGENERATE FIXTURE:\n  " + "\n  ".join(problems), file=sys.stderr)
        return 0 if args.allow_degenerate else 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
