#!/usr/bin/env python3
"""Self-tests of the reference (fast; no ResNet forward). Run from the repository root:

    python3 -m pytest -q export/reference/test_reference.py    # or: python3 export/reference/test_reference.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import neat_reference as ref  # noqa: E402

PTH = HERE.parent.parent / "tests" / "fixtures" / "pth"
TINY = dict(num_camera=1, vert_anchors=1, horz_anchors=1, onet_hidden_size=8, onet_blocks=1)


def test_grids_are_the_official_ones():
    cfg = ref.NeatRefConfig()
    plan = ref.plan_grid(cfg)[0]
    assert plan.shape == (5, 3)
    assert torch.equal(plan, torch.tensor([[-12.8, 128.0, float(t)] for t in range(5)]))
    light = ref.light_grid(cfg)[0]
    assert light.shape == (512, 3)
    assert light[0].tolist() == [0.0, 128.0, 0.0]
    assert light[31].tolist() == [0.0, -128.0, 0.0]
    assert light[32, 0].item() == np.float32(128.0 / 15.0)
    assert light[511].tolist() == [128.0, -128.0, 0.0]


def test_crop_window_is_centre_256():
    from PIL import Image

    arr = np.zeros((300, 400, 3), np.uint8)
    arr[22, 72] = [1, 2, 3]  # first pixel inside the crop
    arr[21, 72] = arr[22, 71] = [9, 9, 9]  # just outside
    arr[277, 327] = [4, 5, 6]  # last pixel inside
    crop = ref.scale_and_crop(Image.fromarray(arr), 1, 256)
    assert crop.shape == (3, 256, 256)
    assert crop[:, 0, 0].tolist() == [1, 2, 3]
    assert crop[:, 255, 255].tolist() == [4, 5, 6]
    assert int(crop.sum()) == 21


def test_tiny_decoder_checkpoint_loads_and_errors_name_the_key():
    cfg = ref.NeatRefConfig(**TINY)
    dec = ref.NeatDecoder(cfg).eval()
    state = torch.load(PTH / "decoder_tiny.pth", weights_only=True)
    ref.load_state(dec, state, "decoder_tiny.pth")
    assert torch.equal(dec.state_dict()["fc_att.weight"], state["fc_att.weight"])
    for name, needle in [("decoder_tiny_missing_key.pth", "blocks.0.bn_1.conv_beta.weight"),
                         ("decoder_tiny_bad_shape.pth", "fc_att.weight")]:
        try:
            ref.load_state(ref.NeatDecoder(cfg).eval(), torch.load(PTH / name, weights_only=True), name)
        except ValueError as e:
            assert needle in str(e), str(e)
        else:
            raise AssertionError(f"{name} was accepted")


def test_decoder_attention_is_a_distribution_and_iterations_differ():
    cfg = ref.NeatRefConfig(attention_iters=2, **TINY)
    cfg.vert_anchors = cfg.horz_anchors = 2  # 4 tokens
    dec = ref.NeatDecoder(cfg).eval()
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for n, t in dec.state_dict().items():
            if t.dtype == torch.float32:
                t.copy_(ref._dev_value(n, t, gen))
        tokens = torch.randn(1, 4, 512, generator=gen)
        q = torch.cat((ref.plan_grid(cfg), ref.light_grid(cfg)), 1)
        occ, off, att = ref.decode(dec, cfg, q, torch.tensor([[1.5, -12.0]]), tokens)
    assert len(occ) == 2 and att[-1].shape == (1, 4, q.shape[1])
    assert torch.allclose(att[-1].sum(1), torch.ones(1, q.shape[1]), atol=1e-6)
    assert (off[1] - off[0]).abs().max() > 1e-4


if __name__ == "__main__":
    for name, fn in list(globals().items()):
        if name.startswith("test_"):
            fn()
            print("ok", name)
