"""Sparse 3-D convolution in plain PyTorch (gather, matrix product, scatter-add), for
SECOND's voxel encoder.

Why not spconv: spconv 2.3.8 (with cumm 0.7.11) computes the forward pass on CPU
correctly, but its CPU backward pass calls ``torch.cuda.current_stream()`` (an error with
the CPU torch wheel) and, with that call bypassed, returns wrong weight gradients (we
measured finite differences of 11.8 against a gradient of -4.7 for one weight of a
SubMConv3d, and no weight of a strided SparseConv3d right); docs/perception.md. Here
autograd differentiates ordinary tensor operations, so the gradients are right by
construction, on CPU and GPU alike.

A sparse tensor is ``features`` (n, c) at integer ``coords`` (n, 4): batch, z, y, x, in a
grid of ``shape`` (z, y, x). :class:`SubMConv3d` keeps the active sites (submanifold);
:class:`SparseConv3d` with a stride makes every site that a kernel centred on it would
reach active; both match ``torch.nn.functional.conv3d`` on the densified tensor at the
output's active sites (tests/test_perception.py).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import torch
from torch import nn


@dataclass
class SparseTensor:
    """Features (n, c) at coords (n, 4) = (batch, z, y, x) in a grid ``shape`` (z, y, x)."""

    features: torch.Tensor
    coords: torch.Tensor
    shape: tuple[int, int, int]
    batch_size: int
    # The submanifold rulebook (input and output index pairs per kernel offset) of these
    # coords, shared by every SubMConv3d at this resolution (spconv's ``indice_key``).
    rules: dict = field(default_factory=dict, repr=False)

    def keys(self, coords: torch.Tensor | None = None) -> torch.Tensor:
        """A unique int64 per site (batch-major, then z, y, x) of ``coords`` (default its
        own)."""
        c = self.coords if coords is None else coords
        z, y, x = self.shape
        return ((c[:, 0] * z + c[:, 1]) * y + c[:, 2]) * x + c[:, 3]

    def dense(self) -> torch.Tensor:
        """(batch, c, z, y, x), zero at inactive sites."""
        out = self.features.new_zeros(self.batch_size, self.features.shape[1], *self.shape)
        b, z, y, x = self.coords.long().unbind(1)
        out[b, :, z, y, x] = self.features
        return out

    def replace(self, features: torch.Tensor) -> SparseTensor:
        """The same sites (and rulebook) with other features."""
        return SparseTensor(features, self.coords, self.shape, self.batch_size, self.rules)


def _lookup(sorted_keys: torch.Tensor, order: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Index into the unsorted key array of each ``query`` key, -1 where absent."""
    pos = torch.searchsorted(sorted_keys, query).clamp(max=max(len(sorted_keys) - 1, 0))
    if not len(sorted_keys):
        return torch.full_like(query, -1)
    found = sorted_keys[pos] == query
    return torch.where(found, order[pos], torch.full_like(query, -1))


class _SparseConvBase(nn.Module):
    def __init__(self, cin: int, cout: int, kernel: int = 3, bias: bool = False):
        super().__init__()
        self.kernel = kernel
        self.offsets = list(itertools.product(range(kernel), repeat=3))
        # weight[k] (cin, cout) is conv3d's weight[:, :, dz, dy, dx].T for offset k;
        # initialised as torch's Conv3d: uniform within 1 / sqrt(fan-in).
        bound = (len(self.offsets) * cin) ** -0.5
        self.weight = nn.Parameter(
            torch.empty(len(self.offsets), cin, cout).uniform_(-bound, bound)
        )
        self.bias = nn.Parameter(torch.zeros(cout)) if bias else None

    def _rules(self, x: SparseTensor, out_coords: torch.Tensor, stride, pad) -> list:
        """(offset, input rows, output rows) of every kernel offset with a pair: output
        site ``o`` takes input site ``o * stride - pad + k`` (per axis z, y, x)."""
        sorted_keys, order = torch.sort(x.keys())
        dev = out_coords.device
        base = out_coords[:, 1:] * torch.tensor(stride, device=dev) - torch.tensor(pad, device=dev)
        limit = torch.tensor(x.shape, device=dev)
        rules = []
        for k, (dz, dy, dx) in enumerate(self.offsets):
            src = base + torch.tensor([dz, dy, dx], device=dev)
            inside = ((src >= 0) & (src < limit)).all(1)
            idx = _lookup(sorted_keys, order, x.keys(torch.cat([out_coords[:, :1], src], 1)))
            hit = torch.nonzero(inside & (idx >= 0)).squeeze(1)
            if len(hit):
                rules.append((k, idx[hit], hit))
        return rules

    def _convolve(
        self, x: SparseTensor, out_coords: torch.Tensor, out_shape, stride, pad, rules: list
    ) -> SparseTensor:
        out = x.features.new_zeros(len(out_coords), self.weight.shape[2])
        for k, src, dst in rules:
            out.index_add_(0, dst, x.features[src] @ self.weight[k])
        if self.bias is not None:
            out = out + self.bias
        return SparseTensor(out, out_coords, out_shape, x.batch_size)


class SubMConv3d(_SparseConvBase):
    """Submanifold sparse convolution (odd kernel, stride 1): the output is active where
    the input is."""

    def forward(self, x: SparseTensor) -> SparseTensor:
        """The convolution of ``x`` at its own active sites (the rules cached on ``x``)."""
        key = ("subm", self.kernel)
        pad = (self.kernel // 2,) * 3
        if key not in x.rules:
            x.rules[key] = self._rules(x, x.coords, (1, 1, 1), pad)
        y = self._convolve(x, x.coords, x.shape, (1, 1, 1), pad, x.rules[key])
        y.rules = x.rules  # the same sites
        return y


class SparseConv3d(_SparseConvBase):
    """Strided sparse convolution (kernel ``kernel``, ``stride`` and ``padding`` per axis
    z, y, x or for all three): an output site is active if its kernel window holds an
    active input site."""

    def __init__(
        self, cin: int, cout: int, kernel: int = 3, stride=2, padding=1, bias: bool = False
    ):
        super().__init__(cin, cout, kernel, bias)
        self.stride = (stride,) * 3 if isinstance(stride, int) else tuple(stride)
        self.padding = (padding,) * 3 if isinstance(padding, int) else tuple(padding)

    def out_shape(self, shape) -> tuple[int, int, int]:
        """The dense (z, y, x) shape of the output of an input of dense ``shape``."""
        return tuple(
            (n + 2 * p - self.kernel) // s + 1
            for n, s, p in zip(shape, self.stride, self.padding, strict=True)
        )

    def forward(self, x: SparseTensor) -> SparseTensor:
        """The strided convolution of ``x``: active where a kernel window holds an input site."""
        shape = self.out_shape(x.shape)
        c = x.coords
        stride = torch.tensor(self.stride, device=c.device)
        pad = torch.tensor(self.padding, device=c.device)
        cand = []
        # Output o reaches input i when i = o * stride - pad + k: o = (i + pad - k) / stride.
        for dz, dy, dx in self.offsets:
            num = c[:, 1:] + pad - torch.tensor([dz, dy, dx], device=c.device)
            ok = (num % stride == 0).all(1)
            o = num // stride
            ok &= ((o >= 0) & (o < torch.tensor(shape, device=c.device))).all(1)
            cand.append(torch.cat([c[ok, :1], o[ok]], 1))
        cand = torch.cat(cand)
        z, y, x_ = shape
        keys = ((cand[:, 0] * z + cand[:, 1]) * y + cand[:, 2]) * x_ + cand[:, 3]
        uniq = torch.unique(keys)  # sorted: a deterministic output order
        b = uniq // (z * y * x_)
        rem = uniq % (z * y * x_)
        coords = torch.stack([b, rem // (y * x_), (rem // x_) % y, rem % x_], 1)
        rules = self._rules(x, coords, self.stride, self.padding)
        return self._convolve(x, coords, shape, self.stride, self.padding, rules)


class SparseBatchNormReLU(nn.Module):
    """Batch norm and ReLU over the active sites' features."""

    def __init__(self, c: int):
        super().__init__()
        self.bn = nn.BatchNorm1d(c)

    def forward(self, x: SparseTensor) -> SparseTensor:
        """Batch norm and ReLU of ``x``'s features, its sites unchanged."""
        return x.replace(torch.relu(self.bn(x.features)))
