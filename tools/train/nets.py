"""The package's two small networks, in torch (training only; the package runs their ONNX exports).

``TinyStereoNet`` (contract ``stereo``, SPEC 4.8)
    Shared features at 1/4 resolution; a correlation cost volume over
    ``D = max_disp_px / 4`` disparities, ``c_d(x) = <f_L(x), f_R(x - d)> / C``,
    beside a classical one, ``-mean_c |I_L(x) - I_R(x - d)|`` of the 4x4-pooled
    normalised images (it gives the aggregation a usable signal from the
    first step; a CPU training budget is short);
    a small 2D encoder-decoder over the volume and the left features gives
    per-disparity logits; the soft-argmin ``d = 4 * sum_d softmax(l)_d d`` is
    sub-pixel; a residual refinement at 1/2 resolution guided by the left
    image sharpens edges; bilinear upsampling gives full resolution.

``TinyStereoNetFast`` (the shipped ``tiny_stereo.onnx``)
    The same design cut for a 2-core CPU: 8-channel correlation features, the
    classical volume on the pooled grey image (``-|g_L(x) - g_R(x - d)|``),
    1x1 reductions before the 3x3 convolutions at 1/4 resolution, bilinear
    2x upsampling as a fixed transposed convolution, and a learned residual
    per 2x2 sub-pixel (DepthToSpace) at full resolution. 37 ms against 52 ms
    for ``TinyStereoNet`` at 640x512 in onnxruntime (random weights, 2 threads).

``TinySparseEncoder`` + ``TinySparsePoints`` (contracts ``sparse-encoder`` / ``sparse-points``)
    SENDD's split: features ``f2, f4, f8`` (strides 2, 4, 8) once per frame;
    per point, coarse to fine, the source descriptor is correlated with a
    ``(2r+1)^2`` window of the destination features around the current
    estimate (starting at the initial guess), and a small MLP reads the
    correlations and returns a displacement (soft-argmax of the window plus
    a learned residual). The last stage also returns a confidence.

Images come in as RGB 0-255 ``[1, 3, H, W]``; each net normalises them itself
(per-image mean and standard deviation per channel), so exposure differences
between views and frames matter less.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.LeakyReLU(0.1))


def normalise(x: torch.Tensor) -> torch.Tensor:
    """Per-image, per-channel standardisation of an RGB 0-255 batch."""
    mean = x.mean(dim=(2, 3), keepdim=True)
    std = ((x - mean) ** 2).mean(dim=(2, 3), keepdim=True).sqrt()
    return (x - mean) / (std + 1.0)


# --------------------------------------------------------------------------- stereo

#: Bins on each side of the best one that the soft-argmin averages (1/4-resolution pixels).
LOCAL_BINS = 2
#: TinyStereoNetFast's output is NaN where less than this share of the matching distribution lies within
#: LOCAL_BINS of its peak: the majority rule, not a tuned value (the model card reports the coverage).
MIN_MASS = 0.5
#: A pixel is also invalid where the left and right views disagree: the right view's winner at
#: ``x - d*`` (the best bin over the same logits, read along the right image) is more than this many
#: 1/4-resolution bins from ``d*`` (the left-right check of SGBM's ``disp12MaxDiff``). One bin: the
#: two winners are integer bins of a coarse volume, so a tolerance of one absorbs their rounding;
#: fixed before any evaluation, not tuned. None = no check.
LR_MAX_BINS = 1



class _StereoMatching(nn.Module):
    """What both stereo nets share: the normalised-image features and the local soft-argmin."""

    def _matching_parameters(self) -> None:
        """The volumes' learned scales and the soft-argmin's fixed weights (registered last, in this order)."""
        # the logits are the matching costs, scaled, plus what the aggregation learns on top
        # (a residual: the distribution peaks at the classical winner from the first step)
        self.raw_scale = nn.Parameter(torch.tensor(8.0))
        self.vol_scale = nn.Parameter(torch.tensor(1.0))
        self.register_buffer("disp_values", torch.arange(self.D, dtype=torch.float32).view(1, -1, 1, 1))
        soft = torch.stack([torch.arange(self.D, dtype=torch.float32), torch.ones(self.D)])
        self.register_buffer("soft_weight", soft.view(2, self.D, 1, 1))

    def features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """1/2-resolution features, 1/4-resolution features, and the 1/4-pooled normalised image."""
        n = normalise(x)
        h2 = self.f2(n)
        return h2, self.f4(h2), F.avg_pool2d(n, 4)

    def local_soft_argmin(self, logits: torch.Tensor
                          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``sum_d d e^{l_d} / sum_d e^{l_d}`` over the bins within LOCAL_BINS of the best one.

        A plain soft-argmin over all bins is pulled off by every other mode of the volume. Returns
        the 1/4-resolution disparity ``[B, 1, h, w]``, ``e^{l - max l}`` ``[B, D, h, w]``, the
        two local sums ``[B, 2, h, w]`` (``sum d e``, ``sum e``) and the best bin ``[B, 1, h, w]``
        (int64, the left-right check reuses it).
        """
        best = logits.argmax(1, keepdim=True)
        near = ((self.disp_values - best.to(logits.dtype)).abs() <= LOCAL_BINS).to(logits.dtype)
        exp = torch.exp(logits - logits.amax(1, keepdim=True))
        sums = F.conv2d(exp * near, self.soft_weight)
        return sums[:, :1] / sums[:, 1:], exp, sums, best


class TinyStereoNet(_StereoMatching):
    def __init__(self, max_disp_px: int = 128) -> None:
        super().__init__()
        assert max_disp_px % 4 == 0
        self.D = max_disp_px // 4
        self.f2 = conv(3, 8, 2)
        self.f4 = nn.Sequential(conv(8, 16, 2), conv(16, 16), nn.Conv2d(16, 16, 3, 1, 1))
        self.proj = nn.Sequential(nn.Conv2d(16, 8, 1), nn.LeakyReLU(0.1))
        a = 24
        self.agg0 = conv(2 * self.D + 8, a)
        self.down = nn.Sequential(conv(a, 48, 2), conv(48, 48))
        self.up = nn.Sequential(nn.Conv2d(48 + a, a, 1), nn.LeakyReLU(0.1))
        self.logits = nn.Conv2d(a, self.D, 3, 1, 1)
        self.refine = nn.Sequential(conv(8 + 1, 16), nn.Conv2d(16, 1, 3, 1, 1))
        # 1x1 convolutions with fixed weights do the two channel reductions (the cost volume's
        # channel mean and the soft-argmin's sums): onnxruntime runs them far faster than
        # ReduceMean / Softmax along the channel axis.
        self.register_buffer("mean_weight", torch.full((self.D, 16, 1, 1), 1.0 / 16))
        self.register_buffer("raw_weight", torch.full((self.D, 3, 1, 1), -1.0 / 3))
        self._matching_parameters()

    def raw_volume(self, rl: torch.Tensor, rr: torch.Tensor) -> torch.Tensor:
        """``-mean_c |I_L(x) - I_R(x - d)|`` of the pooled images: a classical matching cost, right from step 0."""
        w = rl.shape[-1]
        rr_pad = F.pad(rr, (self.D, 0))
        diffs = torch.cat([(rl - rr_pad[..., self.D - d:self.D - d + w]).abs() for d in range(self.D)], 1)
        return F.conv2d(diffs, self.raw_weight, groups=self.D)

    def cost_volume(self, fl: torch.Tensor, fr: torch.Tensor) -> torch.Tensor:
        w = fl.shape[-1]
        fr_pad = F.pad(fr, (self.D, 0))
        prods = torch.cat([fl * fr_pad[..., self.D - d:self.D - d + w] for d in range(self.D)], 1)
        return F.conv2d(prods, self.mean_weight, groups=self.D)

    def forward(self, left: torch.Tensor, right: torch.Tensor, *, all_outputs: bool = False):
        l2, l4, lraw = self.features(left)
        _, r4, rraw = self.features(right)
        vol = self.cost_volume(l4, r4)
        raw = F.avg_pool2d(self.raw_volume(lraw, rraw), 3, 1, 1)  # 3x3 box aggregation
        x = self.agg0(torch.cat([vol, raw, self.proj(l4)], 1))
        y = self.down(x)
        y = F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
        x = self.up(torch.cat([x, y], 1))
        logits = self.logits(x) + self.raw_scale * raw + self.vol_scale * vol
        d4, _, _, _ = self.local_soft_argmin(logits)  # 1/4-resolution pixels
        d2 = F.interpolate(d4 * 2.0, scale_factor=2.0, mode="bilinear", align_corners=False)
        d2 = d2 + self.refine(torch.cat([l2, d2 / 32.0], 1))
        d1 = F.interpolate(d2 * 2.0, scale_factor=2.0, mode="bilinear", align_corners=False)
        if all_outputs:
            return d1, F.interpolate(d4 * 4.0, scale_factor=4.0, mode="bilinear", align_corners=False), logits
        return d1


class FixedUpsample2x(nn.Module):
    """Bilinear 2x upsampling of a one-channel map as a fixed transposed convolution.

    Weights ``[1/4, 3/4, 3/4, 1/4]`` per axis, stride 2, padding 1: the same values as
    ``F.interpolate(scale_factor=2, mode="bilinear", align_corners=False)`` away from the
    border; onnxruntime runs it several times faster than its Resize operator.
    """

    def __init__(self) -> None:
        super().__init__()
        k = torch.tensor([0.25, 0.75, 0.75, 0.25])
        self.register_buffer("weight", (k[:, None] * k[None, :]).view(1, 1, 4, 4))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # replicate-pad by one so the border rows get the interpolation, not a fade to zero
        y = F.conv_transpose2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), self.weight, stride=2, padding=1)
        return y[..., 2:-2, 2:-2]


class TinyStereoNetFast(_StereoMatching):
    """The stereo net made for a 2-core CPU budget (see the module docstring).

    Against :class:`TinyStereoNet`: 8-channel correlation features (half the volume's
    memory traffic), 1x1 reductions before every 3x3 convolution at 1/4 resolution,
    fixed transposed-convolution upsampling and a learned 2x2 sub-pixel residual
    (DepthToSpace) instead of Resize at full resolution.
    """

    def __init__(self, max_disp_px: int = 128, *, min_mass: float = MIN_MASS,
                 lr_max_bins: int | None = LR_MAX_BINS) -> None:
        super().__init__()
        assert max_disp_px % 4 == 0
        self.D = max_disp_px // 4
        # not buffers: the invalidation rules are not learned, and the checkpoints do not carry them
        self.min_mass = float(min_mass)
        self.lr_max_bins = lr_max_bins
        self.f2 = conv(3, 8, 2)
        self.f4 = nn.Sequential(conv(8, 16, 2), conv(16, 16))
        self.corr = nn.Conv2d(16, 8, 1)
        self.proj = nn.Sequential(nn.Conv2d(16, 8, 1), nn.LeakyReLU(0.1))
        a = 24
        self.agg0 = nn.Sequential(nn.Conv2d(2 * self.D + 8, a, 1), nn.LeakyReLU(0.1), conv(a, a))
        self.down = nn.Sequential(conv(a, 32, 2), conv(32, 32))
        self.up = nn.Sequential(nn.Conv2d(32 + a, a, 1), nn.LeakyReLU(0.1))
        self.logits = nn.Conv2d(a, self.D, 1)
        self.refine2 = nn.Sequential(nn.Conv2d(8 + 1, 8, 1), nn.LeakyReLU(0.1), nn.Conv2d(8, 1 + 4, 3, 1, 1))
        self.up2 = FixedUpsample2x()
        self.register_buffer("mean_weight", torch.full((self.D, 8, 1, 1), 1.0 / 8))
        self.register_buffer("grey_weight", torch.full((1, 3, 1, 1), 1.0 / 3))
        self._matching_parameters()

    def volumes(self, fl, fr, gl, gr) -> tuple[torch.Tensor, torch.Tensor]:
        """Correlation ``<f_L(x), f_R(x-d)> / C`` and ``-|g_L(x) - g_R(x-d)|`` as ``[B, D, h, w]``.

        ``f`` are the ``[B, C, h, w]`` correlation features, ``g`` the ``[B, 1, h, w]`` pooled grey
        images; the right view is zero-padded on the left for ``x < d``.
        """
        w = fl.shape[-1]
        fr_pad = F.pad(fr, (self.D, 0))
        gr_pad = F.pad(gr, (self.D, 0))
        prods = torch.cat([fl * fr_pad[..., self.D - d:self.D - d + w] for d in range(self.D)], 1)
        # the channel mean as a grouped 1x1 convolution with fixed weights (faster than ReduceMean)
        vol = F.conv2d(prods, self.mean_weight, groups=self.D)
        raw = -torch.cat([(gl - gr_pad[..., self.D - d:self.D - d + w]).abs() for d in range(self.D)], 1)
        return vol, raw

    def forward(self, left: torch.Tensor, right: torch.Tensor, *, all_outputs: bool = False):
        l2, l4, lraw = self.features(left)
        _, r4, rraw = self.features(right)
        vol, raw = self.volumes(self.corr(l4), self.corr(r4), F.conv2d(lraw, self.grey_weight),
                                F.conv2d(rraw, self.grey_weight))
        raw = F.avg_pool2d(raw, 3, 1, 1)
        x = self.agg0(torch.cat([vol, raw, self.proj(l4)], 1))
        y = F.interpolate(self.down(x), size=x.shape[-2:], mode="nearest")
        x = self.up(torch.cat([x, y], 1))
        logits = self.logits(x) + self.raw_scale * raw + self.vol_scale * vol
        d4, exp, sums, best = self.local_soft_argmin(logits)
        d2 = self.up2(d4 * 2.0)
        r = self.refine2(torch.cat([l2, d2 / 32.0], 1))
        d2 = d2 + r[:, :1]
        # full resolution: the bilinear upsampling plus a learned residual per 2x2 sub-pixel
        d1 = self.up2(d2 * 2.0) + F.pixel_shuffle(r[:, 1:], 2)
        if all_outputs:
            return d1, self.up2(self.up2(d4 * 4.0)), logits
        if self.min_mass <= 0 and self.lr_max_bins is None:
            return d1
        # invalid (NaN) where less than min_mass of the softmax lies within LOCAL_BINS of the winner: a
        # matching distribution with no clear peak (occlusions, textureless or repeated texture)
        mass = sums[:, 1:] / F.conv2d(exp, self.soft_weight[1:])
        keep4 = mass >= self.min_mass
        if self.lr_max_bins is not None:
            keep4 = keep4 & self.left_right_consistent(logits, best)
        keep = F.interpolate(keep4.to(d1.dtype), scale_factor=4.0, mode="nearest") > 0.5
        return torch.where(keep, d1, torch.full_like(d1, float("nan")))

    def left_right_consistent(self, logits: torch.Tensor, best_l: torch.Tensor) -> torch.Tensor:
        """``[B, 1, h, w]`` bool: the left winner ``d*(x)`` (``best_l``, int64) and the right view's winner at
        ``x - d*(x)`` agree.

        ``logits[:, d, :, x]`` scores left pixel ``x`` against right pixel ``x - d``; read along the
        right image, right pixel ``r`` has the candidates ``logits[:, d, :, r + d]`` (the volume
        skewed by one column per bin), and its winner is their argmax. Left pixels whose match falls
        left of the image (``x - d* < 0``) are inconsistent.
        """
        w = logits.shape[-1]
        padded = F.pad(logits, (0, self.D), value=-1e4)  # no candidate beyond the right border
        skewed = torch.cat([padded[:, d:d + 1, :, d:d + w] for d in range(self.D)], 1)
        best_r = skewed.argmax(1, keepdim=True)
        x_r = torch.arange(w, device=logits.device).view(1, 1, 1, w) - best_l
        back = torch.gather(best_r, 3, x_r.clamp(min=0))
        return (x_r >= 0) & ((back - best_l).abs() <= self.lr_max_bins)


# --------------------------------------------------------------------------- sparse flow


#: Feature levels: stride px, channels, zero padding in feature pixels (covers the widest window, 2r + 2).
LEVELS = {"f2": (2, 8, 2), "f4": (4, 16, 3), "f8": (8, 16, 4)}

#: (level, window radius in feature pixels) per stage, coarse to fine; r + 1 <= the level's padding.
STAGES = (("f8", 3), ("f8", 2), ("f4", 2), ("f2", 1))


class TinySparseEncoder(nn.Module):
    """Unit-length features (correlations are cosines) at strides 2, 4, 8, zero-padded, channels last.

    Each level comes out as ``[B, h + 2p, w + 2p, C]``: the padding lets a window near the border be
    gathered without bounds tests, and channels last make a feature pixel one contiguous row, so
    :func:`gather_window` fetches a ``S x S`` window as ``S^2`` rows of one Gather. (The first export
    emitted "strip maps", each cell holding its row's next ``S`` pixels, to gather ``S`` rows instead;
    building them was half of the encoder's time and 22 MB a frame at 640x512, for a point graph that
    is no faster, and the same weights give the same answers in both layouts.)
    """

    def __init__(self) -> None:
        super().__init__()
        self.s2 = conv(3, 8, 2)
        self.s4 = nn.Sequential(conv(8, 16, 2), conv(16, 16))
        self.s8 = nn.Sequential(conv(16, 24, 2), conv(24, 24))
        self.o2 = nn.Conv2d(8, LEVELS["f2"][1], 3, 1, 1)
        self.o4 = nn.Conv2d(16, LEVELS["f4"][1], 3, 1, 1)
        self.o8 = nn.Conv2d(24, LEVELS["f8"][1], 3, 1, 1)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``[B, 3, H, W]`` RGB 0-255 -> padded channels-last maps ``f2, f4, f8`` ``[B, h+2p, w+2p, C]``."""
        h2 = self.s2(normalise(image))
        h4 = self.s4(h2)
        h8 = self.s8(h4)
        out = []
        for name, o, h in (("f2", self.o2, h2), ("f4", self.o4, h4), ("f8", self.o8, h8)):
            p = LEVELS[name][2]
            f = o(h)
            # F.normalize's arithmetic without its expand_as, a frame-sized copy in the exported graph
            f = f / torch.linalg.vector_norm(f, dim=1, keepdim=True).clamp_min(1e-12)
            out.append(F.pad(f, (p, p, p, p)).permute(0, 2, 3, 1))
        return tuple(out)


def flat_level(pmap: torch.Tensor, level: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """A padded map as one table of feature pixels, with what :func:`gather_window` needs of its shape.

    Parameters
    ----------
    pmap : ``[B, h+2p, w+2p, C]`` or unbatched ``[h+2p, w+2p, C]`` padded map (:class:`TinySparseEncoder`)

    Returns
    -------
    table : ``[B * (h+2p) * (w+2p), C]``, rows y then x (then the batch)
    last_x, last_y : the largest column and row index of one map (0-d int64)
    rows_per_map : ``(h+2p) * (w+2p)`` when batched (added per batch item to its indices), else 0

    The shape is read once per map and level, not once per window: in the exported graph every
    ``.shape`` is a node, and the point graph runs several times a frame on a few hundred points, where
    the number of nodes, not the arithmetic, sets its time.
    """
    hp, wp = pmap.shape[-3], pmap.shape[-2]
    rows_per_map = hp * wp if pmap.dim() == 4 else 0
    return pmap.reshape(-1, LEVELS[level][1]), wp - 1, hp - 1, rows_per_map


def gather_window(level_map: tuple, q: torch.Tensor, r: int, level: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``S x S`` integer-grid features (``S = 2r + 2``) around feature coordinates ``q``.

    Parameters
    ----------
    level_map : :func:`flat_level` of the level's padded map
    q : ``[B, N, 2]`` (or ``[N, 2]`` with an unbatched map) feature-map coordinates ``(x, y)``
        (pixel centres at integers)

    Returns
    -------
    window : ``[B, N, S*S, C]`` (or ``[N, S*S, C]``), rows y then x, starting at ``floor(q) - r``
    frac : like ``q``, ``q - floor(q)``

    Correlations are linear in the features, so interpolating the integer-grid
    correlations afterwards (:func:`interpolate`) is exact bilinear sampling.
    Windows reaching past the padding are clamped to the map's edge.
    """
    table, last_x, last_y, rows_per_map = level_map
    p = LEVELS[level][2]
    sw = 2 * r + 2
    fl = torch.floor(q)
    base = fl.long() + (p - r)
    d = torch.arange(sw, device=q.device)
    ix = torch.clamp(base[..., 0:1] + d, min=0, max=last_x)  # [B, N, S]
    iy = torch.clamp(base[..., 1:2] + d, min=0, max=last_y)
    idx = (iy * (last_x + 1)).unsqueeze(-1) + ix.unsqueeze(-2)  # [B, N, S, S]
    if q.dim() == 3:
        idx = idx + (torch.arange(q.shape[0], device=q.device) * rows_per_map).view(-1, 1, 1, 1)
    rows = torch.index_select(table, 0, idx.reshape(-1))
    return rows.reshape(q.shape[:-2] + (-1, sw * sw, LEVELS[level][1])), q - fl


def interpolate(grid: torch.Tensor, frac: torch.Tensor) -> torch.Tensor:
    """Bilinear interpolation of values on an ``S x S`` integer grid ``[..., S, S]`` -> ``[..., S-1, S-1]``.

    ``frac`` is ``[..., 2]``, the ``(x, y)`` fractions (slices, not indexing: an index is a node of its own).
    """
    fx = frac[..., 0:1].unsqueeze(-1)
    fy = frac[..., 1:2].unsqueeze(-1)
    top = grid[..., :-1, :-1] * (1 - fx) + grid[..., :-1, 1:] * fx
    bottom = grid[..., 1:, :-1] * (1 - fx) + grid[..., 1:, 1:] * fx
    return top * (1 - fy) + bottom * fy


class TinySparsePoints(nn.Module):
    """The per-point head: coarse-to-fine window correlation, an MLP per stage, a confidence at the end.

    One code path for training (batched maps ``[B, ., ., C]``, points ``[B, N, 2]``) and export
    (unbatched maps, points ``[N, 2]``). It is written for a small exported graph (shapes read once per
    level, slices instead of indexing, no batch axis in the unbatched graph): 0.25 against 0.35 ms at one
    point and 6.1 against 8.1 ms at 1000 points for the first export of the same weights, whose answers
    are the same bits (``reexport_sparse.py``, ``tools/bench_sparse_graphs.py``, 2026-12-20).
    """

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        heads = []
        for i, (_, r) in enumerate(STAGES):
            k = (2 * r + 1) ** 2
            g = torch.arange(-r, r + 1, dtype=torch.float32)
            oy, ox = torch.meshgrid(g, g, indexing="ij")
            self.register_buffer(f"off{i}", torch.stack([ox.reshape(-1), oy.reshape(-1)], 1))
            heads.append(nn.Sequential(nn.Linear(k + 1, hidden), nn.LeakyReLU(0.1), nn.Linear(hidden, hidden),
                                       nn.LeakyReLU(0.1), nn.Linear(hidden, 3)))
        self.heads = nn.ModuleList(heads)
        # soft-argmax sharpness per stage (log scale): correlations are cosines in [-1, 1]
        self.log_temperature = nn.Parameter(torch.full((len(STAGES),), 2.3))

    def forward(self, src_f2, src_f4, src_f8, dst_f2, dst_f4, dst_f8, src_points, init_points,
                all_outputs: bool = False):
        """Padded maps ``[B, ., ., C]`` (or unbatched), points ``[B, N, 2]`` (or ``[N, 2]``), pixels."""
        src_maps = {"f2": src_f2, "f4": src_f4, "f8": src_f8}
        dst_maps = {"f2": dst_f2, "f4": dst_f4, "f8": dst_f8}
        levels = sorted({lv for lv, _ in STAGES})
        src_flat = {lv: flat_level(src_maps[lv], lv) for lv in levels}
        dst_flat = {lv: flat_level(dst_maps[lv], lv) for lv in levels}
        src, cur = src_points, init_points
        lead = src.shape[:-2]  # (B,) or ()
        desc = {}
        for level in levels:
            stride = LEVELS[level][0]
            window, frac = gather_window(src_flat[level], (src + 0.5) / stride - 0.5, 0, level)
            corners = window.reshape(lead + (-1, 2, 2, LEVELS[level][1])).transpose(-1, -3).transpose(-1, -2)
            desc[level] = interpolate(corners, frac.unsqueeze(-2)).reshape(lead + (-1, LEVELS[level][1]))
        outs = []
        conf_logit = cur[..., 0:1] * 0
        for i, (level, r) in enumerate(STAGES):
            stride = LEVELS[level][0]
            sw = 2 * r + 2
            window, frac = gather_window(dst_flat[level], (cur + 0.5) / stride - 0.5, r, level)
            grid = torch.matmul(window, desc[level].unsqueeze(-1))  # [B, N, S'*S', 1] cosines
            corr = interpolate(grid.reshape(lead + (-1, sw, sw)), frac).reshape(lead + (-1, (sw - 1) ** 2))
            out = self.heads[i](torch.cat([corr, corr.amax(-1, keepdim=True)], -1))
            weights = torch.softmax(corr * self.log_temperature[i].exp(), -1)
            expected = torch.matmul(weights, getattr(self, f"off{i}"))  # [B, N, 2] feature pixels
            cur = cur + (expected + out[..., 0:2]) * stride
            conf_logit = out[..., 2:3]
            outs.append(cur)
        conf_logit = conf_logit.squeeze(-1)
        if all_outputs:
            return outs, conf_logit
        return cur, torch.sigmoid(conf_logit)
