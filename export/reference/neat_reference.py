#!/usr/bin/env python3
"""Independent PyTorch reference of the NEAT driving network (test-time path).

Written for neat-rt from the NEAT paper (Chitta, Prakash, Geiger, ICCV 2021)
and the facts of the official code (MIT, github.com/autonomousvision/neat):
module layout and parameter names, the ImageNet normalisation applied to raw
0..255 values, the token order, the recurrent attention loop, the query grids
and the ``plan`` decoding. It shares no code with the Rust exporter, so the
golden test compares two implementations written apart.

Only the inference path is implemented: eval mode, batch 1 in practice
(batch > 1 works), dropout absent (it is the identity in eval mode).

Parameter names equal the official ``Encoder`` / ``Decoder`` state dicts:
encoder ``img_emb.features.*`` (torchvision resnet34), ``pos_emb``,
``vel_emb.*``, ``blocks.N.{ln1,ln2,attn.{key,query,value,proj},mlp.{0,2}}.*``,
``ln_f.*``; decoder ``fc_p.*``, ``blocks_att.N.*``, ``bn_att.*``, ``fc_att.*``,
``blocks.N.*``, ``bn.*``, ``fc_occ.*``, ``fc_off.*``.

Library use:

    cfg = NeatRefConfig(attention_iters=2)
    enc, dec = build(cfg)
    load_safetensors(enc, dec, "weights.safetensors")       # encoder./decoder. keys
    # or load_official_checkpoints(enc, dec, "best_encoder.pth", "best_decoder.pth")
    crops = load_crops(["front.png", "left.png", "right.png"], cfg)   # uint8 [S,3,256,256]
    out = run_frame(enc, dec, cfg, crops, velocity_mps=4.2, target_m=(1.5, -12.0))
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclasses.dataclass
class NeatRefConfig:
    """The official GlobalConfig values the test-time path depends on."""

    num_camera: int = 3
    seq_len: int = 1
    pred_len: int = 4
    scale: int = 1
    crop_px: int = 256
    resolution_m_per_px: float = 1 / 5.5
    axis_px: float = 256.0
    offset_px: float = 128.0
    num_class: int = 5
    vert_anchors: int = 8
    horz_anchors: int = 8
    n_layer: int = 2
    n_embd: int = 512
    n_head: int = 4
    block_exp: int = 4
    attention_iters: int = 2
    onet_hidden_size: int = 128
    onet_blocks: int = 5
    plan_points: int = 1
    plan_scale: float = 0.1
    plan_iters: int = 1
    light_x_steps: int = 16
    light_y_steps: int = 32
    red_light_class: int = 3

    @property
    def tot_len(self) -> int:
        return self.seq_len + self.pred_len

    @property
    def anchors(self) -> int:
        return self.vert_anchors * self.horz_anchors

    @property
    def num_images(self) -> int:
        return self.num_camera * self.seq_len

    @property
    def num_tokens(self) -> int:
        return self.num_images * self.anchors


# ----------------------------------------------------------------------------
# Encoder: ResNet-34 per image -> 8x8 tokens, + position + velocity, transformer
# ----------------------------------------------------------------------------


class _HeadedSelfAttention(nn.Module):
    """Multi-head self-attention over all tokens (no mask), then an output projection."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.n_head = heads
        self.key = nn.Linear(width, width)
        self.query = nn.Linear(width, width)
        self.value = nn.Linear(width, width)
        self.proj = nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        b, n, width = h.shape
        d = width // self.n_head

        def heads(t: torch.Tensor) -> torch.Tensor:  # [b, n, width] -> [b, heads, n, d]
            return t.reshape(b, n, self.n_head, d).permute(0, 2, 1, 3)

        q, k, v = heads(self.query(h)), heads(self.key(h)), heads(self.value(h))
        scores = torch.matmul(q, k.transpose(2, 3)) * (1.0 / math.sqrt(d))
        mixed = torch.matmul(torch.softmax(scores, dim=-1), v)  # [b, heads, n, d]
        return self.proj(mixed.permute(0, 2, 1, 3).reshape(b, n, width))


class _TransformerLayer(nn.Module):
    """Pre-norm transformer layer: x + attn(ln1 x), then x + mlp(ln2 x), ReLU MLP."""

    def __init__(self, width: int, heads: int, expansion: int) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(width)
        self.ln2 = nn.LayerNorm(width)
        self.attn = _HeadedSelfAttention(width, heads)
        # indices 0 and 2 carry the weights, as in the official state dict
        self.mlp = nn.Sequential(
            nn.Linear(width, expansion * width),
            nn.ReLU(),
            nn.Linear(expansion * width, width),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln1(x))
        return x + self.mlp(self.ln2(x))


class _ImageTrunk(nn.Module):
    """Holds torchvision's resnet34 under the attribute name ``features``."""

    def __init__(self) -> None:
        super().__init__()
        import torchvision  # only needed when an encoder is built

        self.features = torchvision.models.resnet34(weights=None)


class NeatEncoder(nn.Module):
    """Images [B, S, 3, H, W] (raw RGB 0..255, order front, left, right per time
    step) and speed [B] (m/s) -> tokens [B, S*anchors, n_embd]."""

    def __init__(self, cfg: NeatRefConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.img_emb = _ImageTrunk()
        self.pos_emb = nn.Parameter(torch.zeros(1, cfg.num_tokens, cfg.n_embd))
        self.vel_emb = nn.Linear(1, cfg.n_embd)
        self.blocks = nn.Sequential(
            *[_TransformerLayer(cfg.n_embd, cfg.n_head, cfg.block_exp) for _ in range(cfg.n_layer)]
        )
        self.ln_f = nn.LayerNorm(cfg.n_embd)
        self.register_buffer("_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def image_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """Per-image ResNet-34 trunk, pooled to vert x horz anchors, as tokens."""
        b, s = images.shape[:2]
        # The official normalisation is applied to the raw 0..255 values (no /255).
        x = (images.reshape(b * s, *images.shape[2:]) - self._mean) / self._std
        r = self.img_emb.features
        x = r.maxpool(r.relu(r.bn1(r.conv1(x))))
        x = r.layer4(r.layer3(r.layer2(r.layer1(x))))
        x = F.adaptive_avg_pool2d(x, (self.cfg.vert_anchors, self.cfg.horz_anchors))
        # [b*s, C, va, ha] -> tokens ordered image-major, then row-major anchors
        return x.flatten(2).transpose(1, 2).reshape(b, s * self.cfg.anchors, x.shape[1])

    def forward(self, images: torch.Tensor, velocity_mps: torch.Tensor) -> torch.Tensor:
        tokens = self.image_tokens(images)
        speed = self.vel_emb(velocity_mps.reshape(-1, 1))  # [b, C]
        x = self.pos_emb + tokens + speed[:, None, :]
        return self.ln_f(self.blocks(x))


# ----------------------------------------------------------------------------
# Decoder: implicit field conditioned on attention-pooled tokens
# ----------------------------------------------------------------------------


class _CondNorm(nn.Module):
    """Batch norm without affine (running statistics, eval) followed by a
    per-point scale and shift predicted from the conditioning code by 1x1 convs."""

    def __init__(self, cond_width: int, width: int) -> None:
        super().__init__()
        self.conv_gamma = nn.Conv1d(cond_width, width, 1)
        self.conv_beta = nn.Conv1d(cond_width, width, 1)
        self.bn = nn.BatchNorm1d(width, affine=False)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.conv_gamma(cond) * self.bn(x) + self.conv_beta(cond)


class _FieldBlock(nn.Module):
    """Residual block: x + fc_1(relu(cbn_1(fc_0(relu(cbn_0(x)))))), widths equal."""

    def __init__(self, cond_width: int, width: int) -> None:
        super().__init__()
        self.bn_0 = _CondNorm(cond_width, width)
        self.bn_1 = _CondNorm(cond_width, width)
        self.fc_0 = nn.Conv1d(width, width, 1, bias=False)
        self.fc_1 = nn.Conv1d(width, width, 1, bias=False)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.fc_0(F.relu(self.bn_0(x, cond)))
        return x + self.fc_1(F.relu(self.bn_1(h, cond)))


class NeatDecoder(nn.Module):
    """Field: points [B, P, 5] = (x_px, y_px, t, target_x_px, target_y_px) and
    tokens [B, T, C] -> per-iteration occupancy logits [B, K, P], offsets
    [B, 2, P] (BEV px) and attention weights [B, T, P]."""

    def __init__(self, cfg: NeatRefConfig) -> None:
        super().__init__()
        self.cfg = cfg
        c, h = cfg.n_embd, cfg.onet_hidden_size
        self.fc_p = nn.Conv1d(5, h, 1)
        self.blocks_att = nn.ModuleList([_FieldBlock(c, h) for _ in range(cfg.onet_blocks)])
        self.bn_att = _CondNorm(c, h)
        self.fc_att = nn.Conv1d(h, cfg.num_tokens, 1)
        self.blocks = nn.ModuleList([_FieldBlock(c, h) for _ in range(cfg.onet_blocks)])
        self.bn = _CondNorm(c, h)
        self.fc_occ = nn.Conv1d(h, cfg.num_class, 1)
        self.fc_off = nn.Conv1d(h, 2, 1)

    @staticmethod
    def _branch(blocks: nn.ModuleList, norm: _CondNorm, x, cond):
        for blk in blocks:
            x = blk(x, cond)
        return F.relu(norm(x, cond))

    def forward(self, points: torch.Tensor, tokens: torch.Tensor):
        """Returns lists (one entry per attention iteration) of occupancy,
        offsets and attention weights."""
        if self.cfg.attention_iters < 1:
            raise ValueError("attention_iters must be >= 1 for the test-time path")
        p_feat = self.fc_p(points.transpose(1, 2))  # [B, H, P]
        n_pts = p_feat.shape[2]
        # Iteration 0 conditions every point on the mean token.
        cond = tokens.mean(dim=1)[:, :, None].repeat(1, 1, n_pts)  # [B, C, P]
        occ, off, att = [], [], []
        for _ in range(self.cfg.attention_iters):
            a = self._branch(self.blocks_att, self.bn_att, p_feat, cond)
            weights = torch.softmax(self.fc_att(a), dim=1)  # over tokens, [B, T, P]
            cond = torch.einsum("btp,btc->bcp", weights, tokens)
            o = self._branch(self.blocks, self.bn, p_feat, cond)
            occ.append(self.fc_occ(o))
            off.append(self.fc_off(o))
            att.append(weights)
        return occ, off, att


def build(cfg: NeatRefConfig) -> tuple[NeatEncoder, NeatDecoder]:
    """Both modules, in eval mode."""
    return NeatEncoder(cfg).eval(), NeatDecoder(cfg).eval()


# ----------------------------------------------------------------------------
# Weights
# ----------------------------------------------------------------------------


def _optional(key: str) -> bool:
    """Keys a weight source may lack: the unused ResNet classification head and
    BatchNorm's step counters (not used in eval)."""
    return key.startswith("img_emb.features.fc.") or key.endswith("num_batches_tracked")


def load_state(module: nn.Module, state: dict, what: str) -> None:
    """Loads ``state`` into ``module`` after checking keys, shapes and dtypes;
    raises ValueError naming the offending key."""
    own = module.state_dict()
    for key, ref in own.items():
        if key not in state:
            if _optional(key):
                continue
            raise ValueError(f"{what}: missing key `{key}` (expected shape {list(ref.shape)})")
        got = state[key]
        if _optional(key):
            continue
        if tuple(got.shape) != tuple(ref.shape):
            raise ValueError(
                f"{what}: key `{key}` has shape {list(got.shape)}, expected {list(ref.shape)}"
            )
        if got.dtype != torch.float32:
            raise ValueError(f"{what}: key `{key}` has dtype {got.dtype}, expected float32")
    unexpected = [k for k in state if k not in own]
    if unexpected:
        raise ValueError(f"{what}: unexpected keys {unexpected[:5]}")
    filled = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    missing, _ = module.load_state_dict(filled, strict=False)
    assert all(_optional(k) for k in missing), missing


def load_safetensors(enc: NeatEncoder, dec: NeatDecoder, path: str | Path) -> None:
    """Loads a safetensors file with keys ``encoder.<key>`` / ``decoder.<key>``."""
    from safetensors.torch import load_file

    flat = load_file(str(path))
    parts: dict[str, dict] = {"encoder": {}, "decoder": {}}
    for key, t in flat.items():
        head, _, rest = key.partition(".")
        if head not in parts:
            raise ValueError(f"{path}: key `{key}` has neither an `encoder.` nor a `decoder.` prefix")
        parts[head][rest] = t
    load_state(enc, parts["encoder"], f"{path} (encoder)")
    load_state(dec, parts["decoder"], f"{path} (decoder)")


def load_official_checkpoints(enc, dec, encoder_pth, decoder_pth) -> None:
    """Loads official-style ``best_encoder.pth`` / ``best_decoder.pth``."""
    load_state(enc, torch.load(encoder_pth, map_location="cpu", weights_only=True), str(encoder_pth))
    load_state(dec, torch.load(decoder_pth, map_location="cpu", weights_only=True), str(decoder_pth))


def _unit(gen: torch.Generator, shape) -> torch.Tensor:
    """Uniform in [-1, 1)."""
    return torch.rand(shape, generator=gen) * 2 - 1


def dev_init(enc: NeatEncoder, dec: NeatDecoder, seed: int) -> None:
    """Development weights (the recipe proposed to the exporter for its seeded
    init; the golden fixtures use the exporter's own weights). Every layer is
    non-degenerate (CBN convs and fc_1 non-zero, BN statistics non-trivial) and
    activations stay O(1), so float32 rounding stays far below the 1e-4 golden
    tolerance. U(a) below means uniform in [-a, a); fan_in = in_ch * kh * kw."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for module in (enc, dec):
            for name, t in module.state_dict().items():
                if t.dtype != torch.float32:
                    continue
                t.copy_(_dev_value(name, t, gen))


# Scale factors of the development recipe (see dev_init).
DEV_SCALES = {
    "fc_p": 2.0 / 128.0,  # queries and target are BEV pixels, |v| up to ~200
    "cbn": 0.3,  # gamma / beta vary ~0.3 with the conditioning code
    "fc_1": 0.5,
    "fc_att": 3.0,  # attention logits std ~1.5
    "fc_occ": 3.0,
    "fc_off": 3.0,  # offsets of a few BEV pixels
}


def _dev_value(name: str, t: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    sc = DEV_SCALES
    u = _unit(gen, t.shape)
    fan_in = t[0].numel() if t.dim() > 1 else 1
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "running_mean":
        return 0.1 * u
    if leaf == "running_var":
        return 1.0 + 0.5 * u  # [0.5, 1.5)
    if leaf == "num_batches_tracked":
        return t
    if name.startswith("img_emb."):
        if name == "img_emb.features.conv1.weight":
            # inputs are ImageNet-normalised 0..255 values (|x| up to ~1100)
            return u * (3.0 ** 0.5) / (fan_in ** 0.5 * 400.0)
        if t.dim() == 4:
            return u * (6.0 / fan_in) ** 0.5  # He-uniform
        if leaf == "weight" and ".bn2." in name:
            return 0.3 + 0.1 * u  # damp each residual branch
        if leaf == "weight" and t.dim() == 1:
            return 1.0 + 0.1 * u
        if leaf == "bias" and t.dim() == 1:
            return 0.05 * u
        return 0.01 * u  # unused fc head
    if name == "pos_emb":
        return 0.1 * u
    if name == "vel_emb.weight":
        return 0.1 * u
    if ".ln" in name or name.startswith("ln_f."):
        return (1.0 + 0.1 * u) if leaf == "weight" else 0.1 * u
    if leaf == "bias" and name.endswith("conv_gamma.bias"):
        return 1.0 + 0.1 * u
    if leaf == "bias":
        return {"fc_att": 0.5, "fc_occ": 0.5, "fc_off": 1.0}.get(name.split(".")[0], 0.1) * u
    # weights of linear / 1x1 conv layers
    if name == "fc_p.weight":
        return u * sc["fc_p"]
    if "conv_gamma" in name or "conv_beta" in name:
        return u * sc["cbn"] * (3.0 / fan_in) ** 0.5
    if name.endswith("fc_1.weight"):
        return u * sc["fc_1"] * (3.0 / fan_in) ** 0.5
    for head in ("fc_att", "fc_occ", "fc_off"):
        if name == head + ".weight":
            return u * sc[head] * (3.0 / fan_in) ** 0.5
    return u * (3.0 / fan_in) ** 0.5  # std 1/sqrt(fan_in)


# ----------------------------------------------------------------------------
# Test-time pre- and post-processing (official agent and AttentionField)
# ----------------------------------------------------------------------------


def scale_and_crop(img, scale: int, crop: int) -> np.ndarray:
    """PIL image -> uint8 [3, crop, crop]: resize by 1/scale (PIL default
    filter), then the centre crop (top = h//2 - crop//2, left = w//2 - crop//2)."""
    w, h = img.width // scale, img.height // scale
    arr = np.asarray(img.resize((w, h)))
    top, left = h // 2 - crop // 2, w // 2 - crop // 2
    if top < 0 or left < 0:
        raise ValueError(f"image {img.width}x{img.height} / {scale} is smaller than the crop {crop}")
    return np.ascontiguousarray(arr[top : top + crop, left : left + crop].transpose(2, 0, 1))


def load_crops(paths: Sequence[str | Path], cfg: NeatRefConfig) -> np.ndarray:
    """Loads RGB images (order front, left, right per time step) -> uint8 [S, 3, crop, crop]."""
    from PIL import Image

    if len(paths) != cfg.num_images:
        raise ValueError(f"expected {cfg.num_images} images, got {len(paths)}")
    out = []
    for p in paths:
        with Image.open(p) as im:
            out.append(scale_and_crop(im.convert("RGB"), cfg.scale, cfg.crop_px))
    return np.stack(out)


def _linspace(start: float, end: float, steps: int) -> torch.Tensor:
    return torch.linspace(start, end, steps=steps)


def _grid(xs: torch.Tensor, ys: torch.Tensor, ts: torch.Tensor) -> torch.Tensor:
    gx, gy, gt = torch.meshgrid(xs, ys, ts, indexing="ij")
    return torch.stack((gx, gy, gt), dim=-1).reshape(1, -1, 3).to(torch.float32)


def plan_grid(cfg: NeatRefConfig) -> torch.Tensor:
    """Official ``create_plan_grid(plan_scale, plan_points, 1)``: [1, pp*pp*tot_len, 3]."""
    half = cfg.plan_scale * cfg.axis_px / 2
    xs = _linspace(-half, half, cfg.plan_points)
    ys = cfg.offset_px - _linspace(0, cfg.plan_scale * cfg.axis_px, cfg.plan_points)
    ts = _linspace(0, cfg.tot_len - 1, cfg.tot_len)
    return _grid(xs, ys, ts)


def light_grid(cfg: NeatRefConfig) -> torch.Tensor:
    """Official ``create_light_grid(16, 32, 1)``: [1, 512, 3] at t = 0."""
    xs = _linspace(0, cfg.axis_px / 2, cfg.light_x_steps)
    ys = cfg.offset_px - _linspace(0, cfg.axis_px, cfg.light_y_steps)
    ts = _linspace(0, 1, 1)
    return _grid(xs, ys, ts)


def decode(dec: NeatDecoder, cfg: NeatRefConfig, queries, target_m, tokens):
    """Official ``decode``: target (metres, [B, 2]) / resolution, y += offset,
    appended to every query -> decoder lists (occ, off, att)."""
    tgt = target_m / cfg.resolution_m_per_px
    tgt[:, 1] += cfg.offset_px
    pts = torch.cat((queries, tgt[:, None, :].expand(-1, queries.shape[1], -1)), dim=-1)
    return dec(pts, tokens)


def plan(dec, cfg, target_m, tokens, passes: int):
    """Official ``plan``: refine the plan grid ``passes`` times by the final
    iteration's offsets, mean over grid points per time step, to metres.
    Returns (means [B, tot_len, 2] m, refined grid [B, Q, 3], red-light count).
    The grid is built fresh (the official agent reuses and so accumulates it
    across frames; per frame this is its first-frame behaviour)."""
    grid = plan_grid(cfg).to(tokens.dtype).repeat(target_m.shape[0], 1, 1)
    for _ in range(passes):
        _, off, _ = decode(dec, cfg, grid, target_m, tokens)
        grid[:, :, :2] += off[-1].transpose(1, 2)
    pp = cfg.plan_points * cfg.plan_points
    g = grid.reshape(grid.shape[0], pp, -1, 3)
    means = g[:, :, :, :2].mean(1) * cfg.resolution_m_per_px
    means[:, :, 1] -= cfg.offset_px * cfg.resolution_m_per_px
    occ, _, _ = decode(dec, cfg, light_grid(cfg).to(tokens.dtype), target_m, tokens)
    red = int((torch.argmax(occ[-1], dim=1) == cfg.red_light_class).sum())
    return means, grid, red


@torch.no_grad()
def run_frame(enc, dec, cfg, crops_u8: np.ndarray, velocity_mps: float, target_m, plan_passes=(1, 2),
              dtype=torch.float32):
    """One frame: encoder, the field on the official query set (plan grid then
    light grid), and ``plan`` for each requested number of passes. ``dtype``
    float64 (with modules converted by ``.double()``) gives an error yardstick
    for the float32 path; inputs are rounded to float32 first either way."""
    images = torch.from_numpy(crops_u8).to(torch.float32)[None].to(dtype)  # [1, S, 3, H, W]
    vel = torch.tensor([velocity_mps], dtype=torch.float32).to(dtype)
    tgt = torch.tensor([list(target_m)], dtype=torch.float32).to(dtype)
    tokens = enc(images, vel)
    queries = torch.cat((plan_grid(cfg), light_grid(cfg)), dim=1).to(dtype)
    occ, off, att = decode(dec, cfg, queries, tgt.clone(), tokens)
    result = {
        "features": tokens,
        "queries": queries,
        "occupancy": occ[-1],
        "offsets": off[-1],
        "attention": att[-1],
        "occupancy_iters": occ,
        "offsets_iters": off,
        "attention_iters": att,
    }
    for passes in plan_passes:
        means, grid, red = plan(dec, cfg, tgt.clone(), tokens, passes)
        result[f"plan_means_pass{passes}"] = means[0]
        result[f"waypoints_pass{passes}"] = means[0, cfg.seq_len :]
        result["red_light_count"] = red
    return result
