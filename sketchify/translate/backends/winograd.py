"""Winograd F(m x m, 3 x 3) convolution for the stride-1 3x3 convs, in plain torch.

A ResNet generator spends ~89% of its FLOPs in the 3x3 256->256 convs of its residual blocks.
Winograd's minimal filtering computes each m x m output tile from an (m+2) x (m+2) input tile with
(m+2)^2 elementwise products instead of 9 m^2: (m+2)^2 GEMMs of (tiles, Cin) @ (Cin, Cout). The
``fast`` path uses F(8x8, 3x3) (``DEFAULT_TILE``): the 64x64 trunk maps of a 256x256 input split
into 8x8 tiles exactly, 100 products per 64 outputs (5.8x fewer multiplies than a direct conv;
F(4x4) gives 4x). It runs channels-last (NHWC): the tile gather and the scatter back then move
whole pixels (Cin contiguous floats) and each point's GEMM reads (tiles, Cin) rows as they lie.
The 2-D transforms B^T d B and A^T p A are two 1-D passes each, a few rows of tiles at a time, so
the second pass reads what the first left in cache; the filters are transformed once when the
translator is built.

The transform matrices are built from interpolation points (Cook-Toom / Lavin & Gray): A^T and G
from Lagrange interpolation at the points plus the point at infinity, B^T solved exactly in
float64 from the defining identity, then checked. In fp32, F(4x4, 3x3) at points 0, +-1, +-2 is
off from a direct conv by ~1e-5 of the output's scale, F(8x8, 3x3) at 0, +-1, +-2, +-1/2, +-3/4 by
~2e-4 at worst and ~4e-5 on average (the tests bound both); after the per-sample norms and the
uint8 truncation that is ~0.003-0.006 gray levels on average on a resnet_9blocks, rarely 2 at one
pixel.

Every image is convolved on its own (each GEMM row is one tile of one image), so outputs do not
depend on what else is in a batch.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional as F

from sketchify.translate.backends.toomcook import DEFAULT_TILE, POINTS, R, matrices

__all__ = ["DEFAULT_TILE", "POINTS", "R", "TapConv", "WinogradConv3x3", "matrices", "transformed_filters"]


def _rows_per_chunk(floats_per_row: int, rows: int) -> int:
    """Rows of tiles per transform chunk: about 1 MB of fp32, at least one row."""
    return max(1, min(rows, (1 << 18) // max(1, floats_per_row)))


def transformed_filters(weight: torch.Tensor, m: int, panel: int | None = None) -> torch.Tensor:
    """U[a, b] = G w G^T for F(m x m, 3 x 3), (Cout, Cin, 3, 3) -> (n*n, Cin, Cout); or, with
    ``panel``, each point's (Cin, Cout) in panels of ``panel`` columns, (n*n, Cout/panel, Cin,
    panel): the layout the native GEMM streams (a panel's rows are contiguous).

    One GEMM by kron(G, G) from the filters taken in the output's order (an einsum, or batched
    3x3 matmuls, took seconds per checkpoint), in the weight's dtype: its rounding (~1e-7) is far
    below Winograd's own."""
    _, g, _ = matrices(m)
    n = m + R - 1
    cout, cin = weight.shape[:2]
    kron = torch.from_numpy(np.kron(g, g)).to(weight.device, weight.dtype)  # (n*n, 9)
    if panel is None:
        taps = weight.permute(1, 0, 2, 3).reshape(cin * cout, R * R)
        return (kron @ taps.T).view(n * n, cin, cout)
    if cout % panel:
        raise ValueError(f"{cout} output channels are not panels of {panel}")
    taps = weight.reshape(cout // panel, panel, cin, R * R).permute(0, 2, 1, 3)
    return (kron @ taps.reshape(-1, R * R).T).view(n * n, cout // panel, cin, panel)


class WinogradConv3x3:
    """A stride-1, unpadded ("valid") 3x3 conv, as ``F.conv2d(x, weight, bias)``.

    ``weight`` (Cout, Cin, 3, 3) is transformed once to (n^2, Cin, Cout). ``__call__`` takes
    (B, Cin, H, W) with H, W >= 3 of any size (tiles past the edge are zero-padded and cropped)
    and returns (B, Cout, H - 2, W - 2) in the input's memory format (channels-last in, as the
    ``fast`` path runs, channels-last out; NCHW in, NCHW out, at the cost of two layout copies).
    """

    def __init__(
        self, weight: torch.Tensor, bias: torch.Tensor | None, m: int = DEFAULT_TILE
    ) -> None:
        if weight.dim() != 4 or weight.shape[-2:] != (R, R):
            raise ValueError(f"Winograd needs a 3x3 kernel, got {tuple(weight.shape)}")
        at, _, bt = matrices(m)
        self.m, self.n = m, m + R - 1
        dtype, device = weight.dtype, weight.device
        # U[a, b] = G w G^T, for the batched GEMM, as one GEMM by kron(G, G) (an einsum, or
        # batched 3x3 matmuls, took seconds per checkpoint); in the compute dtype: its rounding
        # (~1e-7) is far below Winograd's own
        # (n*n, Cin, Cout): each point's GEMM takes (tiles, Cin) rows straight from a
        # channels-last map and gives (tiles, Cout) rows that are channels-last again
        self.u = transformed_filters(weight.detach().to(device, dtype), m)
        # the 1-D transforms: each 2-D one is two passes, over tile rows then tile columns
        self.bt = torch.from_numpy(bt).to(device, dtype)  # (n, n)
        self.at = torch.from_numpy(at).to(device, dtype)  # (m, n)
        self.bias = None if bias is None else bias.detach().to(device, dtype)
        self.cout = weight.shape[0]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = [self._one(x[i]) for i in range(x.shape[0])]
        y = out[0] if len(out) == 1 else torch.cat(out)
        if x.is_contiguous(memory_format=torch.channels_last):
            return y
        return y.contiguous()  # NCHW in, NCHW out

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (Cin, H, W) -> (1, Cout, H-2, W-2)
        """One image, computed channels-last; the result is a channels-last (1, Cout, ., .)."""
        m, n = self.m, self.n
        cin, h, w = x.shape
        oh, ow = h - R + 1, w - R + 1
        th, tw = -(-oh // m), -(-ow // m)  # tiles per axis, the last ones may overhang
        ph, pw = th * m + R - 1 - h, tw * m + R - 1 - w
        x = x.permute(1, 2, 0)  # (H, W, Cin): a view of a channels-last map
        if ph or pw:
            x = F.pad(x, (0, 0, 0, pw, 0, ph))
        x = x.contiguous()
        sh, sw, sc = x.stride()
        # overlapping tiles as a view (n, n, th, tw, Cin); the gather copies whole pixels
        tiles = x.as_strided((n, n, th, tw, cin), (sh, sw, m * sh, m * sw, sc))
        t, cout = th * tw, self.cout
        rows = _rows_per_chunk(n * n * tw * max(cin, cout), th)
        # input transform B^T d B, a few rows of tiles at a time so that the gathered tiles and
        # the pass over their rows stay in cache for the pass over their columns (one pass over
        # the whole map each, or one GEMM by the Kronecker product, took 1.5-2x longer)
        v = x.new_empty(n, n, th, tw * cin)
        for i in range(0, th, rows):
            r = min(rows, th - i)
            d = tiles[:, :, i : i + r].reshape(n, n * r * tw * cin)  # (r, s, rows, tw*Cin)
            p = (self.bt @ d).view(n, n, r * tw * cin)
            torch.matmul(self.bt, p, out=v[:, :, i : i + r].view(n, n, r * tw * cin))
        prod = torch.bmm(v.view(n * n, t, cin), self.u)  # (n*n, tiles, Cout): the GEMMs
        # output transform A^T p A, by the same rows of tiles, straight into the NHWC map
        pv = prod.view(n, n, th, tw * cout)
        y = x.new_empty(th, m, tw, m, cout)
        for i in range(0, th, rows):
            r = min(rows, th - i)
            o = torch.matmul(self.at, pv[:, :, i : i + r].reshape(n, n, r * tw * cout))
            o = (self.at @ o.view(n, m * r * tw * cout)).view(m, m, r, tw, cout)  # (p, q, ...)
            y[i : i + r].copy_(o.permute(2, 0, 3, 1, 4))  # (rows, p, tw, q, Cout)
        y = y.view(th * m, tw * m, cout)
        if ph or pw:
            y = y[:oh, :ow].contiguous()
        if self.bias is not None:
            y = y.add_(self.bias)
        return y.unsqueeze(0).permute(0, 3, 1, 2)  # the strides torch calls channels-last


class TapConv:
    """A stride-1 valid conv with few output channels (pix2pix's last 7x7, ngf -> 1).

    oneDNN runs it several times slower than its FLOPs warrant (one output channel leaves its
    vector lanes idle); instead one (k*k*Cout, Cin) GEMM gives every tap's contribution at every
    pixel, and k*k shifted adds place them. Same products, summed in another order.

    ``pad`` and ``kernels``: the reflection padding before it (``pad`` pixels) is folded in, the
    shifted adds reading mirrored rows and columns in one native pass (``native.tap_sum``)
    instead of k*k torch passes over a padded map.
    """

    def __init__(
        self, weight: torch.Tensor, bias: torch.Tensor | None, pad: int = 0, kernels=None
    ) -> None:
        cout, cin, self.k, _ = weight.shape
        # (k, k, Cout, Cin) -> (k*k*Cout, Cin): row (a, b, o) is tap (a, b) of output o
        self.w = weight.detach().permute(2, 3, 0, 1).reshape(-1, cin).contiguous()
        self.cout = cout
        self.bias = None if bias is None else bias.detach().to(weight).view(-1, 1, 1)
        self.pad, self.kernels = pad, kernels
        if pad and kernels is None:
            raise ValueError("TapConv folds a reflection padding only with native kernels")

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = [self._one(x[i]) for i in range(x.shape[0])]
        return out[0] if len(out) == 1 else torch.cat(out)

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (Cin, H, W) -> (1, Cout, H-k+1, W-k+1)
        k, (cin, h, w) = self.k, x.shape
        if self.pad:
            p = self.pad
            if not (p < h and p < w):
                raise ValueError(f"reflection padding {p} needs a map larger than {h}x{w}")
            # the GEMM reads a channels-last map as the transpose of its (H*W, Cin) rows (no
            # copy); the kernel sums the taps in one pass, mirrored at the edges
            pixels = x.permute(1, 2, 0).reshape(h * w, cin)
            z = self.w @ pixels.t()  # (k*k*Cout, H*W)
            oh, ow = h + 2 * p - k + 1, w + 2 * p - k + 1
            y = z.new_empty(self.cout, oh, ow)
            self.kernels.tap_sum(z=z, k=k, cout=self.cout, h=h, w=w, p=p, y=y)
        else:
            z = (self.w @ x.reshape(cin, h * w)).view(k, k, self.cout, h, w)
            oh, ow = h - k + 1, w - k + 1
            y = z[0, 0, :, :oh, :ow].clone()
            for a in range(k):
                for b in range(k):
                    if a or b:
                        y += z[a, b, :, a : a + oh, b : b + ow]
        if self.bias is not None:
            y += self.bias
        return y.unsqueeze(0)
