"""Winograd F(m x m, 3 x 3) convolution for the stride-1 3x3 convs, in plain torch.

A ResNet generator spends ~89% of its FLOPs in the 3x3 256->256 convs of its residual blocks.
Winograd's minimal filtering computes each m x m output tile from an (m+2) x (m+2) input tile with
(m+2)^2 elementwise products instead of 9 m^2: (m+2)^2 GEMMs of (Cout, Cin) @ (Cin, tiles). The
``fast`` path uses F(8x8, 3x3) (``DEFAULT_TILE``): the 64x64 trunk maps of a 256x256 input split
into 8x8 tiles exactly, 100 products per 64 outputs (5.8x fewer multiplies than a direct conv;
F(4x4) gives 4x). The 2-D transforms B^T d B and A^T p A are applied as two 1-D passes (rows,
then columns), each one small GEMM over the whole map, so they cost a few memory passes rather
than the (m+2)^2-wide Kronecker products; the filters are transformed once, in float64, when the
translator is built.

The transform matrices are built from interpolation points (Cook-Toom / Lavin & Gray): A^T and G
from Lagrange interpolation at the points plus the point at infinity, B^T solved exactly in
float64 from the defining identity, then checked. In fp32, F(4x4, 3x3) at points 0, +-1, +-2 is
off from a direct conv by ~1e-5 of the output's scale, F(8x8, 3x3) at 0, +-1, +-2, +-1/2, +-3/4 by
~2e-4 at worst and ~4e-5 on average (the tests bound both); after the per-sample norms and the
uint8 truncation that is ~0.003 gray levels on average on a resnet_9blocks, rarely 2 at one pixel.

Every image is convolved on its own (each GEMM column is one tile of one image), so outputs do not
depend on what else is in a batch.
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np
import torch
from torch.nn import functional as F

# m -> interpolation points; n = m + 2 finite-or-infinite points in all (infinity is implicit)
POINTS: dict[int, tuple[Fraction, ...]] = {
    2: (Fraction(0), Fraction(1), Fraction(-1)),
    4: (Fraction(0), Fraction(1), Fraction(-1), Fraction(2), Fraction(-2)),
    6: tuple(Fraction(p) for p in (0, 1, -1, 2, -2, Fraction(1, 2), Fraction(-1, 2))),
    # of the sets tried (+-3/2, +-1/4, +-4 as the last pair), +-3/4 gave the smallest error: on a
    # 256->256 conv of N(0, 1) inputs, 2.4e-4 of the output's largest value at worst, 4e-5 mean
    8: tuple(
        Fraction(p)
        for p in (0, 1, -1, 2, -2, Fraction(1, 2), Fraction(-1, 2), Fraction(3, 4), Fraction(-3, 4))
    ),
}
DEFAULT_TILE = 8
"""Output tile side of the ``fast`` path: 64x64 trunk maps split into 8x8 tiles with no overhang,
100 products per 64 outputs where F(4x4) needs 144 (and a direct conv 576)."""
R = 3  # filter size


@lru_cache(maxsize=8)
def matrices(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-D (A^T (m, n), G (n, r), B^T (n, n)) in float64 with y = A^T [(G g) * (B^T d)]."""
    pts = POINTS[m]
    n = m + R - 1
    at = np.zeros((m, n))
    g = np.zeros((n, R))
    for j, p in enumerate(pts):
        f = np.prod([float(p - q) for q in pts if q != p])
        at[:, j] = [float(p**i) for i in range(m)]
        g[j] = [float(p**k) / f for k in range(R)]
    at[m - 1, n - 1] = 1.0  # the point at infinity: the leading coefficients
    g[n - 1, R - 1] = 1.0
    # B^T from the identity sum_j AT[i,j] G[j,k] BT[j,t] = [t == i + k] for every (i, k, t)
    coef = np.einsum("ij,jk->ikj", at, g).reshape(m * R, n)  # rows (i, k), columns j
    want = np.zeros((m * R, n))
    for i in range(m):
        for k in range(R):
            want[i * R + k, i + k] = 1.0
    bt = np.linalg.lstsq(coef, want, rcond=None)[0]  # (n, n): column t solves for BT[:, t]
    bt = np.round(bt * 576) / 576  # the exact solution is rational with small denominators
    if not np.allclose(coef @ bt, want, atol=1e-12):
        raise ValueError(f"Winograd F({m},{R}) transform did not solve exactly")
    return at, g, bt


class WinogradConv3x3:
    """A stride-1, unpadded ("valid") 3x3 conv, as ``F.conv2d(x, weight, bias)``.

    ``weight`` (Cout, Cin, 3, 3) is transformed once to (n^2, Cout, Cin). ``__call__`` takes
    (B, Cin, H, W) with H, W >= 3 of any size (tiles past the edge are zero-padded and cropped)
    and returns (B, Cout, H - 2, W - 2), contiguous (NCHW: what the per-sample norms read fastest).
    """

    def __init__(
        self, weight: torch.Tensor, bias: torch.Tensor | None, m: int = DEFAULT_TILE
    ) -> None:
        if weight.dim() != 4 or weight.shape[-2:] != (R, R):
            raise ValueError(f"Winograd needs a 3x3 kernel, got {tuple(weight.shape)}")
        at, g, bt = matrices(m)
        self.m, self.n = m, m + R - 1
        dtype, device = weight.dtype, weight.device
        # U[a, b] = G w G^T, laid out (n*n, Cout, Cin) for the batched GEMM, as one GEMM by
        # kron(G, G) straight into that layout (an einsum, or batched 3x3 matmuls, took seconds
        # per checkpoint); in the compute dtype: its rounding (~1e-7) is far below Winograd's own
        cout, cin = weight.shape[:2]
        kron = torch.from_numpy(np.kron(g, g)).to(device, dtype)  # (n*n, 9)
        u = kron @ weight.detach().to(device, dtype).reshape(cout * cin, R * R).T
        self.u = u.view(self.n * self.n, cout, cin)
        # the 1-D transforms: each 2-D one is applied as two passes, rows then columns (2n
        # multiplies per element and axis where the Kronecker product takes n^2)
        self.bt = torch.from_numpy(bt).to(device, dtype)  # (n, n)
        self.at = torch.from_numpy(at).to(device, dtype)  # (m, n)
        self.bias = None if bias is None else bias.detach().to(device, dtype).view(-1, 1, 1)
        self.cout = weight.shape[0]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[0] == 1:
            return self._one(x[0])
        return torch.cat([self._one(x[i]) for i in range(x.shape[0])])

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (Cin, H, W) -> (1, Cout, H-2, W-2)
        m, n = self.m, self.n
        cin, h, w = x.shape
        oh, ow = h - R + 1, w - R + 1
        th, tw = -(-oh // m), -(-ow // m)  # tiles per axis, the last ones may overhang
        ph, pw = th * m + R - 1 - h, tw * m + R - 1 - w
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        x = x.contiguous()
        sc, sh, sw = x.stride()
        # overlapping tiles as a view (n, n, Cin, th, tw), then one copy to (n*n, Cin*tiles)
        tiles = x.as_strided((n, n, cin, th, tw), (sh, sw, sc, m * sh, m * sw))
        t = th * tw
        d = tiles.reshape(n, n * cin * t)  # the one gather copy
        # input transform B^T d B: over a (rows) as one GEMM, then over b for each a
        v = torch.matmul(self.bt, (self.bt @ d).view(n, n, cin * t))  # (n, n, Cin*tiles)
        prod = torch.bmm(self.u, v.view(n * n, cin, t))  # (n*n, Cout, tiles): the GEMMs
        # output transform A^T p A, rows then columns
        y = (self.at @ prod.view(n, n * self.cout * t)).view(m, n, self.cout * t)
        y = torch.matmul(self.at, y)  # (m, m, Cout*tiles)
        y = y.view(m, m, self.cout, th, tw).permute(2, 3, 0, 4, 1)  # (Cout, th, m, tw, m)
        y = y.reshape(self.cout, th * m, tw * m)
        if ph or pw:
            y = y[:, :oh, :ow].contiguous()
        if self.bias is not None:
            y = y.add_(self.bias)
        return y.unsqueeze(0)


class TapConv:
    """A stride-1 valid conv with few output channels (pix2pix's last 7x7, ngf -> 1).

    oneDNN runs it several times slower than its FLOPs warrant (one output channel leaves its
    vector lanes idle); instead one (k*k*Cout, Cin) GEMM gives every tap's contribution at every
    pixel, and k*k shifted adds place them. Same products, summed in another order.
    """

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor | None) -> None:
        cout, cin, self.k, _ = weight.shape
        # (k, k, Cout, Cin) -> (k*k*Cout, Cin): row (a, b, o) is tap (a, b) of output o
        self.w = weight.detach().permute(2, 3, 0, 1).reshape(-1, cin).contiguous()
        self.cout = cout
        self.bias = None if bias is None else bias.detach().to(weight).view(-1, 1, 1)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        out = [self._one(x[i]) for i in range(x.shape[0])]
        return out[0] if len(out) == 1 else torch.cat(out)

    def _one(self, x: torch.Tensor) -> torch.Tensor:  # (Cin, H, W) -> (1, Cout, H-k+1, W-k+1)
        k, (cin, h, w) = self.k, x.shape
        oh, ow = h - k + 1, w - k + 1
        z = (self.w @ x.reshape(cin, h * w)).view(k, k, self.cout, h, w)
        y = z[0, 0, :, :oh, :ow].clone()
        for a in range(k):
            for b in range(k):
                if a or b:
                    y += z[a, b, :, a : a + oh, b : b + ow]
        if self.bias is not None:
            y += self.bias
        return y.unsqueeze(0)
