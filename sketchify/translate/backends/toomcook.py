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
    """1-D (A^T (m, n), G (n, r), B^T (n, n)) in float64 with y = A^T [(G g) * (B^T d)].

    Built in exact rational arithmetic and rounded once: no LAPACK, whose OpenBLAS threads,
    once started, spun beside the translator's own workers (1.3% of a run's CPU, measured)."""
    pts = POINTS[m]
    n = m + R - 1
    at = [[Fraction(0)] * n for _ in range(m)]
    g = [[Fraction(0)] * R for _ in range(n)]
    for j, p in enumerate(pts):
        f = Fraction(1)
        for q in pts:
            if q != p:
                f *= p - q
        for i in range(m):
            at[i][j] = p**i
        for k in range(R):
            g[j][k] = p**k / f
    at[m - 1][n - 1] = Fraction(1)  # the point at infinity: the leading coefficients
    g[n - 1][R - 1] = Fraction(1)
    # B^T from the identity sum_j AT[i,j] G[j,k] BT[j,t] = [t == i + k] for every (i, k, t)
    coef = [[at[i][j] * g[j][k] for j in range(n)] for i in range(m) for k in range(R)]
    want = [[Fraction(int(t == i + k)) for t in range(n)] for i in range(m) for k in range(R)]
    bt = _solve(coef, want, n)
    if bt is None:
        raise ValueError(f"Winograd F({m},{R}) transform did not solve exactly")
    return (np.array(at, dtype=np.float64), np.array(g, dtype=np.float64),
            np.array(bt, dtype=np.float64))  # fmt: skip


def _solve(a: list[list[Fraction]], b: list[list[Fraction]], n: int) -> list[list[Fraction]] | None:
    """X (n x cols) with A X = B exactly for every row of the (rows x n) A, or None."""
    rows = [ra[:] + rb[:] for ra, rb in zip(a, b, strict=True)]
    for col in range(n):  # Gauss-Jordan over the rationals: row col gets column col's pivot
        pick = next((i for i in range(col, len(rows)) if rows[i][col] != 0), None)
        if pick is None:
            return None
        rows[col], rows[pick] = rows[pick], rows[col]
        lead = rows[col][col]
        rows[col] = [v / lead for v in rows[col]]
        for i in range(len(rows)):
            if i != col and rows[i][col] != 0:
                factor = rows[i][col]
                rows[i] = [v - factor * w for v, w in zip(rows[i], rows[col], strict=True)]
    if any(any(v != 0 for v in row) for row in rows[n:]):
        return None  # inconsistent: no exact solution
    return [row[n:] for row in rows[:n]]
