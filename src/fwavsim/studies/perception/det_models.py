"""The LiDAR detectors of the seed paper's Table II, in plain PyTorch: PointPillars,
SECOND and CenterPoint (pillar backbone). PV-RCNN is left out: its point-voxel set
abstraction and RoI-grid pooling are CUDA-only operators in every public implementation,
and a plain-PyTorch one is beyond this study (docs/perception.md says so).

Shared parts, scaled for rooms (objects from 5 cm poles to 2 m sofas) and CPU training:

- the grid: ``Grid`` (a range in the levelled LiDAR frame, x y z up, and a pillar /
  voxel size);
- encoders: :class:`PillarEncoder` (PointPillars' pillar feature net: each point with its
  offsets to the pillar's mean and centre, a linear layer, max over the pillar, scattered
  to a bird's-eye canvas) and :class:`SparseVoxelEncoder` (SECOND: voxel means through
  submanifold and strided sparse 3-D convolutions, :mod:`fwavsim.studies.perception.sparse_conv`,
  then height folded into channels);
- :class:`BEVBackbone`: two convolution stages (the second at stride 2) upsampled and
  concatenated (PointPillars' and SECOND's RPN, two stages instead of three);
- heads: :class:`AnchorHead` (PointPillars, SECOND: two anchors per class per cell, at 0
  and 90 deg, of the class's mean training size; focal loss; residuals ``dx/d, dy/d,
  dz/h, log l/l_a, log w/w_a, log h/h_a, sin(yaw - yaw_a)``, the yaw residual wrapped
  into [-pi/2, pi/2) so that ``yaw_a + asin`` inverts it: :func:`encode_boxes`,
  :func:`decode_boxes`) and :class:`CenterHead`
  (CenterPoint: a Gaussian heat map per class and, at centres, offset, height, log size
  and ``(sin 2 yaw, cos 2 yaw)``).

A box's heading and the heading plus pi give the same box, so no direction classifier:
the yaw is learnt modulo pi (sin of the residual; the doubled angle). Boxes are rows
``x y z dx dy dz yaw`` (:mod:`fwavsim.studies.perception.det_eval`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fwavsim.studies.perception.sparse_conv import (
    SparseBatchNormReLU,
    SparseConv3d,
    SparseTensor,
    SubMConv3d,
)

MODELS = ("pointpillars", "second", "centerpoint")
LABELS = {
    "pointpillars": "PointPillars",
    "second": "SECOND",
    "centerpoint": "CenterPoint (pillars)",
}


@dataclass(frozen=True)
class Grid:
    """The detection range [m] (x, y, z low and high, levelled LiDAR frame) and the
    pillar / voxel edge ``voxel_m`` (x, y) and height ``voxel_z_m`` (SECOND)."""

    lo: tuple[float, float, float] = (-4.0, -4.0, -1.6)
    hi: tuple[float, float, float] = (4.0, 4.0, 2.4)
    voxel_m: float = 0.1
    voxel_z_m: float = 0.2

    @property
    def nx(self) -> int:
        """Pillars (voxels) along x."""
        return round((self.hi[0] - self.lo[0]) / self.voxel_m)

    @property
    def ny(self) -> int:
        """Pillars (voxels) along y."""
        return round((self.hi[1] - self.lo[1]) / self.voxel_m)

    @property
    def nz(self) -> int:
        """Voxels along z (SECOND)."""
        return round((self.hi[2] - self.lo[2]) / self.voxel_z_m)

    def inside(self, xyz: np.ndarray) -> np.ndarray:
        """Whether each point of ``xyz`` (..., 3) [m] lies in the detection range."""
        return np.all((xyz >= np.asarray(self.lo)) & (xyz < np.asarray(self.hi)), axis=-1)


def _batch_points(points: list[torch.Tensor], grid: Grid):
    """Points of a batch inside the grid: (n, 4) x y z intensity, (n,) sample index, and
    the (n,) x and y indices of their pillars."""
    kept, index = [], []
    dev = points[0].device
    lo, hi = torch.tensor(grid.lo, device=dev), torch.tensor(grid.hi, device=dev)
    for b, p in enumerate(points):
        p = p[((p[:, :3] >= lo) & (p[:, :3] < hi)).all(1)]
        kept.append(p)
        index.append(torch.full((len(p),), b, dtype=torch.long, device=dev))
    p = torch.cat(kept)
    ix = ((p[:, 0] - grid.lo[0]) / grid.voxel_m).long().clamp(0, grid.nx - 1)
    iy = ((p[:, 1] - grid.lo[1]) / grid.voxel_m).long().clamp(0, grid.ny - 1)
    return p, torch.cat(index), ix, iy


class PillarEncoder(nn.Module):
    """PointPillars' pillar feature net onto a (batch, channels, ny, nx) canvas."""

    def __init__(self, grid: Grid, channels: int = 32):
        super().__init__()
        self.grid, self.channels = grid, channels
        self.linear = nn.Linear(9, channels, bias=False)
        self.norm = nn.BatchNorm1d(channels)

    def forward(self, points: list[torch.Tensor]) -> torch.Tensor:
        """A batch of point clouds' pillar features, a BEV map (batch, channels, ny, nx)."""
        g = self.grid
        p, b, ix, iy = _batch_points(points, g)
        key = (b * g.ny + iy) * g.nx + ix
        uniq, inv = torch.unique(key, return_inverse=True)
        count = p.new_zeros(len(uniq)).index_add_(0, inv, p.new_ones(len(p)))
        mean = p.new_zeros(len(uniq), 3).index_add_(0, inv, p[:, :3]) / count[:, None]
        centre = torch.stack(
            [(ix.float() + 0.5) * g.voxel_m + g.lo[0], (iy.float() + 0.5) * g.voxel_m + g.lo[1]], 1
        )
        feats = torch.cat([p, p[:, :3] - mean[inv], p[:, :2] - centre], 1)
        x = F.relu(self.norm(self.linear(feats)))
        pillar = x.new_full((len(uniq), self.channels), -torch.inf).scatter_reduce(
            0, inv[:, None].expand(-1, self.channels), x, "amax"
        )
        canvas = x.new_zeros(len(points) * g.ny * g.nx, self.channels)
        canvas[uniq] = pillar
        return canvas.view(len(points), g.ny, g.nx, self.channels).permute(0, 3, 1, 2)


class SparseVoxelEncoder(nn.Module):
    """SECOND's middle encoder: voxel means (x y z intensity), submanifold and strided
    sparse 3-D convolutions (height / 4, plan / 2), height folded into channels."""

    def __init__(self, grid: Grid):
        super().__init__()
        self.grid = grid
        self.layers = nn.ModuleList(
            [
                SubMConv3d(4, 16),
                SparseBatchNormReLU(16),
                SubMConv3d(16, 16),
                SparseBatchNormReLU(16),
                SparseConv3d(16, 32, 3, (2, 1, 1), 1),
                SparseBatchNormReLU(32),
                SubMConv3d(32, 32),
                SparseBatchNormReLU(32),
                SparseConv3d(32, 64, 3, 2, 1),
                SparseBatchNormReLU(64),
                SubMConv3d(64, 64),
                SparseBatchNormReLU(64),
            ]
        )
        shape = (grid.nz, grid.ny, grid.nx)
        for layer in self.layers:
            if isinstance(layer, SparseConv3d):
                shape = layer.out_shape(shape)
        self.out_shape = shape
        self.channels = 64 * shape[0]

    def forward(self, points: list[torch.Tensor]) -> torch.Tensor:
        """A batch of point clouds' voxel features, height in channels (batch, c, y, x)."""
        g = self.grid
        p, b, ix, iy = _batch_points(points, g)
        iz = ((p[:, 2] - g.lo[2]) / g.voxel_z_m).long().clamp(0, g.nz - 1)
        key = ((b * g.nz + iz) * g.ny + iy) * g.nx + ix
        uniq, inv = torch.unique(key, return_inverse=True)
        count = p.new_zeros(len(uniq)).index_add_(0, inv, p.new_ones(len(p)))
        feats = p.new_zeros(len(uniq), 4).index_add_(0, inv, p) / count[:, None]
        coords = torch.stack(
            [
                uniq // (g.nz * g.ny * g.nx),
                (uniq // (g.ny * g.nx)) % g.nz,
                (uniq // g.nx) % g.ny,
                uniq % g.nx,
            ],
            1,
        )
        x = SparseTensor(feats, coords, (g.nz, g.ny, g.nx), len(points))
        for layer in self.layers:
            x = layer(x)
        d = x.dense()  # (batch, 64, z, y, x)
        return d.flatten(1, 2)


def _block(cin: int, cout: int, n: int, stride: int) -> nn.Sequential:
    layers = []
    for i in range(n):
        layers += [
            nn.Conv2d(cin if i == 0 else cout, cout, 3, stride if i == 0 else 1, 1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        ]
    return nn.Sequential(*layers)


class BEVBackbone(nn.Module):
    """Two stages (``width`` channels at stride 1, twice that at stride 2), each brought
    to stride 1 and concatenated: (batch, 2 ``width`` x 2... ) = ``out_channels``."""

    def __init__(self, cin: int, width: int = 32):
        super().__init__()
        self.stage1 = _block(cin, width, 3, 1)
        self.stage2 = _block(width, 2 * width, 4, 2)
        self.up1 = nn.Sequential(
            nn.Conv2d(width, width, 1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True)
        )
        self.up2 = nn.Sequential(
            nn.ConvTranspose2d(2 * width, width, 2, 2, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.out_channels = 2 * width

    def forward(self, x):
        """The BEV map ``x`` through two stages, upsampled to the first's size, concatenated."""
        a = self.stage1(x)
        b = self.stage2(a)
        return torch.cat([self.up1(a), self.up2(b)[..., : a.shape[2], : a.shape[3]]], 1)


def _focal(logits: torch.Tensor, target: torch.Tensor, alpha=0.25, gamma=2.0) -> torch.Tensor:
    """Sigmoid focal loss (Lin et al.), summed."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pt = p * target + (1 - p) * (1 - target)
    w = alpha * target + (1 - alpha) * (1 - target)
    return (w * (1 - pt) ** gamma * ce).sum()


def _nearest_aligned(boxes: torch.Tensor) -> torch.Tensor:
    """(x0, y0, x1, y1) of each box turned to the nearer of 0 and 90 deg (PointPillars'
    matching boxes)."""
    turned = torch.abs(torch.sin(boxes[:, 6])) > math.sqrt(0.5)
    dx = torch.where(turned, boxes[:, 4], boxes[:, 3])
    dy = torch.where(turned, boxes[:, 3], boxes[:, 4])
    return torch.stack(
        [boxes[:, 0] - dx / 2, boxes[:, 1] - dy / 2, boxes[:, 0] + dx / 2, boxes[:, 1] + dy / 2], 1
    )


def _aligned_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    lo = torch.maximum(a[:, None, :2], b[None, :, :2])
    hi = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (hi - lo).clamp(min=0).prod(-1)
    area = lambda x: (x[:, 2:] - x[:, :2]).prod(-1)  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter).clamp(min=1e-9)


def wrap_half_turn(angle: torch.Tensor) -> torch.Tensor:
    """``angle`` [rad] modulo pi, in [-pi/2, pi/2) (a box turned by pi is the same box)."""
    return torch.remainder(angle + math.pi / 2, math.pi) - math.pi / 2


def encode_boxes(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """The residuals (k, 7) of ``boxes`` (k, 7) against their ``anchors`` (k, 7):
    centre over the anchor's diagonal (x, y) and height (z), log size ratios, and the
    sine of the yaw difference wrapped into [-pi/2, pi/2) (where the sine is one to one)."""
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    return torch.stack(
        [
            (boxes[:, 0] - anchors[:, 0]) / diag,
            (boxes[:, 1] - anchors[:, 1]) / diag,
            (boxes[:, 2] - anchors[:, 2]) / anchors[:, 5],
            *torch.log(boxes[:, 3:6] / anchors[:, 3:6]).unbind(1),
            torch.sin(wrap_half_turn(boxes[:, 6] - anchors[:, 6])),
        ],
        1,
    )


def decode_boxes(deltas: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """The boxes (k, 7) of residuals ``deltas`` (k, 7) on ``anchors`` (k, 7), the inverse of
    :func:`encode_boxes` (the yaw modulo pi, in [-pi/2, pi/2) of the anchor's)."""
    diag = torch.sqrt(anchors[:, 3] ** 2 + anchors[:, 4] ** 2)
    return torch.stack(
        [
            anchors[:, 0] + deltas[:, 0] * diag,
            anchors[:, 1] + deltas[:, 1] * diag,
            anchors[:, 2] + deltas[:, 2] * anchors[:, 5],
            *(anchors[:, 3:6] * torch.exp(deltas[:, 3:6].clamp(max=4))).unbind(1),
            anchors[:, 6] + torch.asin(deltas[:, 6].clamp(-1, 1)),
        ],
        1,
    )


class AnchorHead(nn.Module):
    """Class-specific anchors (two headings per class per cell), a score and seven box
    residuals each."""

    POS, NEG = 0.45, 0.3  # BEV IoU thresholds of positive and negative anchors

    def __init__(
        self, cin: int, grid_shape, cell_m: float, lo, sizes: np.ndarray, z_centres: np.ndarray
    ):
        super().__init__()
        ny, nx = grid_shape
        n_classes = len(sizes)
        self.n_classes, self.per_cell = n_classes, 2 * n_classes
        self.cls = nn.Conv2d(cin, self.per_cell, 1)
        self.box = nn.Conv2d(cin, 7 * self.per_cell, 1)
        nn.init.constant_(self.cls.bias, -math.log((1 - 0.01) / 0.01))
        ys, xs = torch.meshgrid(torch.arange(ny), torch.arange(nx), indexing="ij")
        cx = (xs.float() + 0.5) * cell_m + lo[0]
        cy = (ys.float() + 0.5) * cell_m + lo[1]
        anchors = []
        for c in range(n_classes):
            for yaw in (0.0, math.pi / 2):
                a = torch.zeros(ny, nx, 7)
                a[..., 0], a[..., 1], a[..., 2] = cx, cy, float(z_centres[c])
                a[..., 3:6] = torch.as_tensor(sizes[c], dtype=torch.float32)
                a[..., 6] = yaw
                anchors.append(a)
        self.register_buffer("anchors", torch.stack(anchors, 2).view(-1, 7))  # (cells*A, 7)
        self.register_buffer(
            "anchor_class", torch.arange(n_classes).repeat_interleave(2).repeat(ny * nx)
        )

    def forward(self, x):
        """The anchors' class logits (batch, anchors) and box deltas (batch, anchors, 7)."""
        b = x.shape[0]
        scores = self.cls(x).permute(0, 2, 3, 1).reshape(b, -1)
        deltas = self.box(x).permute(0, 2, 3, 1).reshape(b, -1, 7)
        return scores, deltas

    def targets(self, boxes: torch.Tensor, labels: torch.Tensor):
        """Per anchor, for ground truth ``boxes`` (m, 7) of classes ``labels`` (m,): the
        score target, whether it counts in the loss, the residual target (n, 7), whether
        it is positive, and the index of its box (n,) (meaningful where positive)."""
        a = self.anchors
        n = len(a)
        dev = a.device
        cls_t = torch.zeros(n, device=dev)
        care = torch.ones(n, dtype=torch.bool, device=dev)
        reg_t = torch.zeros(n, 7, device=dev)
        pos = torch.zeros(n, dtype=torch.bool, device=dev)
        arg = torch.zeros(n, dtype=torch.long, device=dev)
        if len(boxes):
            iou = _aligned_iou(_nearest_aligned(a), _nearest_aligned(boxes))
            iou = torch.where(self.anchor_class[:, None] == labels[None, :], iou, 0.0)
            best, arg = iou.max(1)
            pos = best >= self.POS
            forced = iou.argmax(0)  # every object gets its best anchor
            every = torch.arange(len(boxes), device=dev)
            ok = iou[forced, every] > 0
            pos[forced[ok]] = True
            arg[forced[ok]] = every[ok]
            care = pos | (best < self.NEG)
            reg_t[pos] = encode_boxes(boxes[arg[pos]], a[pos])
            cls_t[pos] = 1.0
        return cls_t, care, reg_t, pos, arg

    def loss(self, out, targets) -> torch.Tensor:
        """Focal and smooth-L1 box loss against (boxes (m, 7), classes (m,)) per sample."""
        scores, deltas = out
        total = scores.new_zeros(())
        for i, (boxes, labels) in enumerate(targets):
            cls_t, care, reg_t, pos, _ = self.targets(boxes, labels)
            n_pos = max(int(pos.sum()), 1)
            total = total + _focal(scores[i][care], cls_t[care]) / n_pos
            if pos.any():
                total = (
                    total
                    + 2.0
                    * F.smooth_l1_loss(deltas[i][pos], reg_t[pos], beta=1 / 9, reduction="sum")
                    / n_pos
                )
        return total / len(targets)

    def decode(self, out, top: int = 300):
        """Per sample: boxes (k, 7), scores (k,), class indices (k,) of the best ``top``."""
        scores, deltas = out
        a = self.anchors
        results = []
        for s, d in zip(torch.sigmoid(scores), deltas, strict=True):
            k = min(top, len(s))
            val, idx = s.topk(k)
            results.append((decode_boxes(d[idx], a[idx]), val, self.anchor_class[idx]))
        return results


class CenterHead(nn.Module):
    """CenterPoint's head: a heat map per class, and at object centres the sub-cell
    offset, height, log size and doubled heading."""

    def __init__(self, cin: int, grid_shape, cell_m: float, lo, n_classes: int):
        super().__init__()
        self.grid_shape, self.cell, self.lo, self.n_classes = grid_shape, cell_m, lo, n_classes
        self.shared = nn.Sequential(
            nn.Conv2d(cin, 64, 3, padding=1, bias=False), nn.BatchNorm2d(64), nn.ReLU(inplace=True)
        )
        self.heat = nn.Conv2d(64, n_classes, 1)
        self.reg = nn.Conv2d(64, 8, 1)  # dx, dy, z, log l, log w, log h, sin 2y, cos 2y
        nn.init.constant_(self.heat.bias, -2.19)

    def forward(self, x):
        """The class heat maps (batch, classes, ny, nx) and box regressions (batch, 8, ny, nx)."""
        y = self.shared(x)
        return self.heat(y), self.reg(y)

    def _cells(self, boxes: torch.Tensor):
        fx = (boxes[:, 0] - self.lo[0]) / self.cell
        fy = (boxes[:, 1] - self.lo[1]) / self.cell
        ny, nx = self.grid_shape
        ix, iy = fx.long().clamp(0, nx - 1), fy.long().clamp(0, ny - 1)
        return fx, fy, ix, iy

    def loss(self, out, targets) -> torch.Tensor:
        """Heat-map and L1 box loss against (boxes (m, 7), classes (m,)) per sample."""
        heat, reg = out
        ny, nx = self.grid_shape
        total = heat.new_zeros(())
        dev = heat.device
        ys = torch.arange(ny, dtype=torch.float32, device=dev)[:, None]
        xs = torch.arange(nx, dtype=torch.float32, device=dev)[None, :]
        for i, (boxes, labels) in enumerate(targets):
            target = torch.zeros(self.n_classes, ny, nx, device=dev)
            if len(boxes):
                fx, fy, ix, iy = self._cells(boxes)
                for k in range(len(boxes)):
                    # A Gaussian of the object's footprint: sigma of a third of its
                    # half-extent in cells, at least half a cell.
                    sigma = max(0.5, float(torch.minimum(boxes[k, 3], boxes[k, 4])) / self.cell / 6)
                    g = torch.exp(-((xs - ix[k]) ** 2 + (ys - iy[k]) ** 2) / (2 * sigma**2))
                    c = int(labels[k])
                    target[c] = torch.maximum(target[c], g)
                    target[c, iy[k], ix[k]] = 1.0
            p = torch.sigmoid(heat[i]).clamp(1e-4, 1 - 1e-4)
            peak = target == 1.0
            n_pos = max(int(peak.sum()), 1)
            pos_loss = -(torch.log(p) * (1 - p) ** 2)[peak].sum()
            neg_loss = -(torch.log(1 - p) * p**2 * (1 - target) ** 4)[~peak].sum()
            total = total + (pos_loss + neg_loss) / n_pos
            if len(boxes):
                r = reg[i][:, iy, ix].T  # (k, 8)
                t = torch.stack(
                    [
                        fx - ix - 0.5,
                        fy - iy - 0.5,
                        boxes[:, 2],
                        *torch.log(boxes[:, 3:6]).unbind(1),
                        torch.sin(2 * boxes[:, 6]),
                        torch.cos(2 * boxes[:, 6]),
                    ],
                    1,
                )
                total = total + 2.0 * F.l1_loss(r, t, reduction="sum") / n_pos
        return total / len(targets)

    def decode(self, out, top: int = 100):
        """Per sample: boxes (k, 7), scores (k,), classes (k,) of the ``top`` heat-map peaks."""
        heat, reg = out
        results = []
        ny, nx = self.grid_shape
        for h, r in zip(torch.sigmoid(heat), reg, strict=True):
            peaks = h * (F.max_pool2d(h[None], 3, 1, 1)[0] == h)
            val, idx = peaks.flatten().topk(min(top, peaks.numel()))
            c, rem = idx // (ny * nx), idx % (ny * nx)
            iy, ix = rem // nx, rem % nx
            rr = r[:, iy, ix].T
            boxes = torch.stack(
                [
                    (ix + 0.5 + rr[:, 0]) * self.cell + self.lo[0],
                    (iy + 0.5 + rr[:, 1]) * self.cell + self.lo[1],
                    rr[:, 2],
                    *torch.exp(rr[:, 3:6].clamp(max=4)).unbind(1),
                    0.5 * torch.atan2(rr[:, 6], rr[:, 7]),
                ],
                1,
            )
            results.append((boxes, val, c))
        return results


class Detector(nn.Module):
    """An encoder, the BEV backbone and a head: ``forward(points)`` (a list of (n, 4)
    tensors, x y z intensity in the levelled frame) gives the head's output, ``loss`` its
    training loss against (boxes, class indices) per sample, ``decode`` its boxes."""

    def __init__(self, name: str, grid: Grid, sizes: np.ndarray, z_centres: np.ndarray):
        super().__init__()
        self.name, self.grid = name, grid
        if name == "second":
            self.encoder = SparseVoxelEncoder(grid)
            cin, (ny, nx) = self.encoder.channels, self.encoder.out_shape[1:]
            cell = grid.voxel_m * grid.nx / nx
        else:
            self.encoder = PillarEncoder(grid)
            cin, ny, nx, cell = self.encoder.channels, grid.ny, grid.nx, grid.voxel_m
        self.backbone = BEVBackbone(cin)
        c = self.backbone.out_channels
        if name == "centerpoint":
            self.head = CenterHead(c, (ny, nx), cell, grid.lo, len(sizes))
        else:
            self.head = AnchorHead(c, (ny, nx), cell, grid.lo, sizes, z_centres)

    def forward(self, points: list[torch.Tensor]):
        """The head's output for a batch of point clouds ((n, 4) x y z [m] intensity each)."""
        return self.head(self.backbone(self.encoder(points)))

    def loss(self, out, targets):
        """The head's training loss of ``out`` against (boxes, class indices) per sample."""
        return self.head.loss(out, targets)

    def decode(self, out):
        """Per sample: the head's boxes (k, 7) [m, rad], scores (k,) and class indices (k,)."""
        return self.head.decode(out)


def build(name: str, grid: Grid, sizes: np.ndarray, z_centres: np.ndarray) -> Detector:
    """Detector ``name`` (one of :data:`MODELS`) for classes of mean training ``sizes``
    (c, 3) and centre heights ``z_centres`` (c,) [m] (the anchors)."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}: one of {', '.join(MODELS)}")
    return Detector(name, grid, np.asarray(sizes, float), np.asarray(z_centres, float))
