#!/usr/bin/env python3
"""Writes the small, real torch.save fixtures that prove the Rust checkpoint reader.

Every file is produced by ``torch.save`` of a real ``nn.Module.state_dict()`` (the
way the official NEAT training script saves ``best_encoder.pth`` /
``best_decoder.pth``), so the pickle layout, the zip container, the
``_metadata`` attribute and the int64 ``num_batches_tracked`` buffers are the
genuine article, only with few and small tensors.

Values are deterministic (a fixed generator seed) and each fixture's exact
contents are written next to it as JSON (key -> dtype, shape, flat values), so
a reader test can compare every element.

Usage (from the repository root):

    python3 export/reference/make_pth_fixtures.py --out tests/fixtures/pth
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import zipfile
from pathlib import Path

import torch
from torch import nn

from neat_reference import NeatDecoder, NeatRefConfig


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def saved_bytes(obj, legacy: bool = False) -> bytes:
    """``torch.save`` into memory (zip format unless ``legacy``)."""
    buf = io.BytesIO()
    torch.save(obj, buf, _use_new_zipfile_serialization=not legacy)
    return buf.getvalue()


def describe(state: dict) -> dict:
    """JSON-able description of a state dict, per key: dtype, shape, the SHA-256
    of the tensor's contiguous little-endian bytes, the first 8 values, and all
    values when there are at most 64."""
    out = {}
    for key, t in state.items():
        flat = t.contiguous().reshape(-1)
        entry = {
            "dtype": str(t.dtype).replace("torch.", ""),
            "shape": list(t.shape),
            "sha256_le": hashlib.sha256(flat.numpy().astype(flat.numpy().dtype.newbyteorder("<")).tobytes()).hexdigest(),
            "head": flat[:8].tolist(),
        }
        if flat.numel() <= 64:
            entry["values"] = flat.tolist()
        out[key] = entry
    return out


def fill_deterministic(module: nn.Module, seed: int) -> None:
    """Gives every parameter and buffer distinct, reproducible, non-trivial values."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in list(module.named_parameters()) + list(module.named_buffers()):
            if t.dtype == torch.int64:
                t.fill_(1234)  # num_batches_tracked: any value, the reader ignores it
            elif name.endswith("running_var"):
                t.copy_(0.5 + torch.rand(t.shape, generator=gen))
            else:
                t.copy_(torch.randn(t.shape, generator=gen) * 0.1)


# --- a miniature "encoder" checkpoint with official key names -----------------


class _Features(nn.Module):
    """Stands in for torchvision's resnet34 under ``img_emb.features``: just the
    stem conv, its BatchNorm (with running stats and num_batches_tracked) and the
    classification head ``fc`` that NEAT never uses (the reader must skip it)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 4, kernel_size=3, bias=False)
        self.bn1 = nn.BatchNorm2d(4)
        self.fc = nn.Linear(4, 3)


class _ImgEmb(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.features = _Features()


class MiniEncoder(nn.Module):
    """A handful of tensors named like the official encoder's state dict."""

    def __init__(self) -> None:
        super().__init__()
        self.img_emb = _ImgEmb()
        self.pos_emb = nn.Parameter(torch.zeros(1, 6, 8))
        self.vel_emb = nn.Linear(1, 8)


# --- a complete decoder for the tiny configuration tiny.toml -------------------


# The reference decoder (`neat_reference.NeatDecoder`, the official names and
# layouts) for the configuration of TINY_TOML below.
TINY_DECODER_CONFIG = NeatRefConfig(
    num_camera=1,
    seq_len=1,
    vert_anchors=1,
    horz_anchors=1,
    onet_hidden_size=8,
    onet_blocks=1,
)


TINY_TOML = """\
# Tiny NEAT configuration matching tests/fixtures/pth/decoder_tiny*.pth.
# n_embd must stay 512 (ResNet-34 width); everything else is shrunk.
num_camera = 1
seq_len = 1
vert_anchors = 1
horz_anchors = 1
onet_hidden_size = 8
onet_blocks = 1
"""

MISSING_KEY = "blocks.0.bn_1.conv_beta.weight"
BAD_SHAPE_KEY = "fc_att.weight"
FLOAT64_KEY = "vel_emb.weight"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("tests/fixtures/pth"))
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    manifest = {"torch_version": torch.__version__, "files": {}}

    def emit(name: str, data: bytes, state: dict | None, note: str) -> None:
        atomic_write_bytes(out / name, data)
        entry = {"bytes": len(data), "note": note}
        if state is not None:
            expected = name.rsplit(".", 1)[0] + ".json"
            atomic_write_bytes(out / expected, json.dumps(describe(state), indent=1).encode())
            entry["expected"] = expected
        manifest["files"][name] = entry

    # 1. valid miniature encoder checkpoint
    enc = MiniEncoder()
    fill_deterministic(enc, seed=11)
    enc_state = enc.state_dict()
    enc_bytes = saved_bytes(enc_state)
    emit("encoder_small.pth", enc_bytes, enc_state,
         "valid: float32 tensors + int64 num_batches_tracked (ignore) + fc.* (ignore)")

    # 2. the same with one float64 tensor
    st64 = enc.state_dict()
    st64[FLOAT64_KEY] = st64[FLOAT64_KEY].to(torch.float64)
    emit("encoder_small_float64.pth", saved_bytes(st64), None,
         f"dtype error: `{FLOAT64_KEY}` is float64")

    # 3. truncated copy of (1): the zip central directory is cut off
    cut = len(enc_bytes) * 2 // 3
    emit("encoder_small_truncated.pth", enc_bytes[:cut], None,
         f"corrupt file: first {cut} of {len(enc_bytes)} bytes of encoder_small.pth")

    # 4. (1) in the pre-1.6 legacy (non-zip) serialisation
    emit("encoder_small_legacy.pth", saved_bytes(enc_state, legacy=True), None,
         "legacy (non-zip) torch.save format of encoder_small.pth (same contents): "
         "read it or refuse it by name")

    # 5. tensors that are views: a storage offset and a shared storage
    base = torch.arange(24, dtype=torch.float32) * 0.25
    views = {
        "vel_emb.weight": base[4:12].reshape(8, 1),  # storage_offset 4, shared storage
        "vel_emb.bias": base[12:20],  # same storage, offset 12
        "pos_emb": base.reshape(1, 3, 8),  # whole storage
    }
    emit("encoder_small_views.pth", saved_bytes(views),
         {k: v.contiguous() for k, v in views.items()},
         "three tensors sharing one storage at offsets 4, 12, 0")

    # 6. complete tiny decoder (valid with tiny.toml)
    dec = NeatDecoder(TINY_DECODER_CONFIG)
    fill_deterministic(dec, seed=12)
    dec_state = dec.state_dict()
    emit("decoder_tiny.pth", saved_bytes(dec_state), dec_state,
         "valid complete decoder for tiny.toml")

    # 7. the same with one key missing
    miss = dec.state_dict()
    del miss[MISSING_KEY]
    emit("decoder_tiny_missing_key.pth", saved_bytes(miss), None,
         f"missing key `{MISSING_KEY}`")

    # 8. the same with one tensor of the wrong shape
    bad = dec.state_dict()
    bad[BAD_SHAPE_KEY] = torch.zeros(2, 8, 1)
    emit("decoder_tiny_bad_shape.pth", saved_bytes(bad), None,
         f"shape error: `{BAD_SHAPE_KEY}` is [2, 8, 1], expected [1, 8, 1]")

    atomic_write_bytes(out / "tiny.toml", TINY_TOML.encode())

    # sanity: every valid file loads back, the truncated one does not
    for name in ["encoder_small.pth", "encoder_small_float64.pth", "decoder_tiny.pth",
                 "encoder_small_legacy.pth", "encoder_small_views.pth"]:
        torch.load(out / name, weights_only=True)
    try:
        torch.load(out / "encoder_small_truncated.pth", weights_only=True)
        raise SystemExit("truncated fixture unexpectedly loads")
    except (RuntimeError, zipfile.BadZipFile, EOFError):
        pass

    atomic_write_bytes(out / "fixtures.json", json.dumps(manifest, indent=1).encode())
    for name, e in manifest["files"].items():
        print(f"{name:34s} {e['bytes']:8d} B  {e['note']}")


if __name__ == "__main__":
    main()
