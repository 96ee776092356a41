#!/usr/bin/env python3
"""Optional cross-check: runs the OFFICIAL NEAT modules (from a local checkout
of github.com/autonomousvision/neat; nothing of it is copied here) and this
repository's independent reference on the same weights and golden inputs, and
prints the max |diff| of every output. Needs torch, torchvision, PIL.

    python3 export/reference/check_against_official.py --official-root /path/to/neat-checkout \
        [--weights W.safetensors | --dev-seed 1] [--iters 1 2 3]

`--official-root` is the directory that contains the official `neat/` package
(only neat/config.py and neat/architectures/*.py are imported). torchvision's
resnet34 is built without pretrained weights (no download).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import neat_reference as ref  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--official-root", type=Path, required=True)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--weights", type=Path)
    g.add_argument("--dev-seed", type=int)
    ap.add_argument("--inputs", type=Path, default=Path("tests/fixtures/inputs.json"))
    ap.add_argument("--iters", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args()

    import torchvision

    real_resnet34 = torchvision.models.resnet34
    torchvision.models.resnet34 = lambda *a, **k: real_resnet34(weights=None)
    sys.path.insert(0, str(args.official_root))
    from neat.architectures import AttentionField  # official code
    from neat.config import GlobalConfig

    inputs = json.loads(args.inputs.read_text())
    base = args.inputs.parent
    worst = 0.0
    for iters in args.iters:
        cfg = ref.NeatRefConfig(attention_iters=iters)
        enc, dec = ref.build(cfg)
        if args.weights:
            ref.load_safetensors(enc, dec, args.weights)
        else:
            ref.dev_init(enc, dec, args.dev_seed)
        crops = ref.load_crops([base / p for p in inputs["images"]], cfg)
        v, tgt = inputs["velocity_mps"], inputs["target_point_m"]
        mine = ref.run_frame(enc, dec, cfg, crops, v, tgt, plan_passes=(1, 2))

        gc = GlobalConfig(attention_iters=iters)
        net = AttentionField(gc, "cpu")
        net.encoder.load_state_dict(enc.state_dict(), strict=True)
        net.decoder.load_state_dict(dec.state_dict(), strict=True)
        net.eval()
        with torch.no_grad():
            images = [torch.from_numpy(c).float()[None] for c in crops]
            velocity = torch.tensor([v], dtype=torch.float32)
            target = torch.tensor([[tgt[0]], [tgt[1]]], dtype=torch.float32)  # agent layout [2, 1]
            feats = net.encoder(images, velocity)
            pg = net.create_plan_grid(gc.plan_scale, gc.plan_points, 1)
            lg = net.create_light_grid(gc.light_x_steps, gc.light_y_steps, 1)
            occ, off, att = net.decode(torch.cat((pg, lg), 1), target, feats)
            res = {}
            for passes in (1, 2):
                means, red = net.plan(target, feats, pg.clone(), lg, gc.plan_points, passes)
                res[passes] = (means[0], int(red))
        diffs = {
            "queries": (mine["queries"] - torch.cat((pg, lg), 1)).abs().max().item(),
            "features": (mine["features"] - feats).abs().max().item(),
            "occupancy": (mine["occupancy"] - occ[-1]).abs().max().item(),
            "offsets": (mine["offsets"] - off[-1]).abs().max().item(),
            "attention": (mine["attention"] - att[-1].squeeze(2)).abs().max().item(),
            "plan_means_pass1": (mine["plan_means_pass1"] - res[1][0]).abs().max().item(),
            "plan_means_pass2": (mine["plan_means_pass2"] - res[2][0]).abs().max().item(),
        }
        same_red = mine["red_light_count"] == res[1][1] == res[2][1]
        worst = max(worst, max(diffs.values()))
        print(f"iters {iters}: red light {mine['red_light_count']} vs official {res[1][1]} "
              f"({'same' if same_red else 'DIFFERENT'}); max|diff| {json.dumps(diffs)}")
        if not same_red:
            return 1
    print(f"worst max|diff| {worst:.3g}")
    return 0 if worst <= 1e-5 else 1


if __name__ == "__main__":
    sys.exit(main())
