"""Winograd (Cook-Toom) transform matrices for F(m x m, 3 x 3), without torch.

The native kernels' generated C source and the torch Winograd path (``winograd.py``) share these
float64 matrices; they live apart so that ``native.py`` and the torch-free engine (``engine.py``)
import no torch (its import alone is ~1 s of a ``translate`` run's start).
"""

from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np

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
