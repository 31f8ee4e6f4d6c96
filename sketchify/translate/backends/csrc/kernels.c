/* The native kernels of the `fast` backend (see native.py for what each does and why).
   params.h and transforms.h are generated per build by native.py: the tile size, channel
   block and vector width as defines, and the Winograd transforms with every coefficient a
   literal, so the compiler drops the zeros and ones. */
#include "params.h"
#include "vectors.h"
#include "transforms.h"

/* Input transform. X: a map whose pixel (h, w) starts at X + h*sxh + w*sxw (C contiguous
   channels, C a multiple of 8), H x W of them; tile (i, j) starts at (i*M, j*M) and spans N x N
   pixels (zeros past the edge). scale/shift: NULL, or a per-channel affine applied to every
   pixel read, then ReLU if relu. V: (T, N*N, C), T = th*tw, tile-major: point (a, b) of tile
   (i, j) at ((i*tw + j)*N*N + a*N + b)*C (a tile's points are one block; the GEMMs read each
   point's (T, C) matrix with a row stride). */
void wino_in(const float *X, long H, long W, long sxh, long sxw, long C, long th, long tw,
             const float *scale, const float *shift, int relu, float *V) {
    float d[N * N * CB] __attribute__((aligned(64)));
    float t[N * N * CB] __attribute__((aligned(64)));
    const v8 zero = {0};
    for (long i = 0; i < th; i++) {
        for (long j = 0; j < tw; j++) {
            float *tile = V + (i * tw + j) * N * N * C;
            /* a tile inside the map is read in place (affine + ReLU, or neither, on the way) */
            const int direct = i * M + N <= H && j * M + N <= W && (!scale || relu);
            for (long c0 = 0; c0 < C; c0 += CB) {
                const long cb = C - c0 < CB ? C - c0 : CB;
                if (direct) {
                    /* rows straight from the map: t[a][k] = sum_r BT[a][r] x[r][k] */
                    const float *x = X + i * M * sxh + j * M * sxw + c0;
                    for (long c = 0; c < cb; c += VW) {
                        if (scale) {
                            const v8 a = LD(scale + c0 + c), b = LD(shift + c0 + c);
                            for (long k = 0; k < N; k++)
                                tr_b_relu(x + k * sxw + c, sxh, t + k * CB + c, N * CB, a, b);
                        } else {
                            for (long k = 0; k < N; k++)
                                tr_b(x + k * sxw + c, sxh, t + k * CB + c, N * CB);
                        }
                    }
                } else {
                    /* an edge tile: gather it with zeros past the edge, then the rows */
                    for (long r = 0; r < N; r++) {
                        const long h = i * M + r;
                        for (long k = 0; k < N; k++) {
                            const long w = j * M + k;
                            float *dst = d + (r * N + k) * CB;
                            const float *src = X + h * sxh + w * sxw + c0;
                            for (long c = 0; c < cb; c += VW) {
                                v8 x = zero;
                                if (h < H && w < W) {
                                    x = LD(src + c);
                                    if (scale) x = x * LD(scale + c0 + c) + LD(shift + c0 + c);
                                    if (scale && relu) x = RELU(x);
                                }
                                ST(dst + c, x);
                            }
                        }
                    }
                    for (long c = 0; c < cb; c += VW)
                        for (long k = 0; k < N; k++)
                            tr_b(d + k * CB + c, N * CB, t + k * CB + c, N * CB);
                }
                /* columns: V[a][b] = sum_k BT[b][k] t[a][k] */
                for (long c = 0; c < cb; c += VW)
                    for (long a = 0; a < N; a++)
                        tr_b(t + a * N * CB + c, CB, tile + a * N * C + c0 + c, C);
            }
        }
    }
}

/* Output transform. P: (T, N*N, C) products, tile-major as V; Y: OH x OW outputs, pixel (h, w)
   at Y + h*syh + w*syw; tile (i, j) writes its M x M outputs at (i*M, j*M) (cropped at the edge),
   plus bias (or NULL). stats: NULL, or 3*C doubles [K, S1, S2]: K is each channel's first output,
   S1 and S2 add up (y - K) and (y - K)^2 over all outputs (shifted sums: the variance keeps its
   digits when the mean is large). */
void wino_out(const float *P, long th, long tw, long C, const float *bias, float *Y, long OH,
              long OW, long syh, long syw, double *stats) {
    float s[N * M * CB] __attribute__((aligned(64)));
    float o[M * M * CB] __attribute__((aligned(64)));
    const v8 zero = {0};
    for (long i = 0; i < th; i++) {
        for (long j = 0; j < tw; j++) {
            const float *tile = P + (i * tw + j) * N * N * C;
            const long ph = OH - i * M < M ? OH - i * M : M, pw = OW - j * M < M ? OW - j * M : M;
            for (long c0 = 0; c0 < C; c0 += CB) {
                const long cb = C - c0 < CB ? C - c0 : CB;
                for (long c = 0; c < cb; c += VW) {
                    /* s[a][q] = sum_b AT[q][b] P[a][b]; o[p][q] = sum_a AT[p][a] s[a][q] */
                    for (long a = 0; a < N; a++)
                        tr_a(tile + a * N * C + c0 + c, C, s + a * M * CB + c, CB);
                    for (long q = 0; q < M; q++) tr_a(s + q * CB + c, M * CB, o + q * CB + c, M * CB);
                    const v8 b = bias ? LD(bias + c0 + c) : zero;
                    v8 pivot = zero, s1 = zero, s2 = zero;
                    if (stats) {
                        if (i == 0 && j == 0)
                            for (long e = 0; e < VW; e++) stats[c0 + c + e] = o[c + e] + b[e];
                        for (long e = 0; e < VW; e++) pivot[e] = (float)stats[c0 + c + e];
                    }
                    for (long p = 0; p < ph; p++) {
                        float *row = Y + (i * M + p) * syh + j * M * syw + c0 + c;
                        for (long q = 0; q < pw; q++) {
                            const v8 y = LD(o + (p * M + q) * CB + c) + b;
                            ST(row + q * syw, y);
                            const v8 e = y - pivot;
                            s1 += e;
                            s2 += e * e;
                        }
                    }
                    if (stats) {
                        for (long e = 0; e < VW; e++) {
                            stats[C + c0 + c + e] += s1[e];
                            stats[2 * C + c0 + c + e] += s2[e];
                        }
                    }
                }
            }
        }
    }
}

/* X[h, w] += Z[h, w] * scale + shift over H x W pixels of C channels (the residual add of a
   block's normalized second conv). */
void residual(float *X, long sxh, long sxw, const float *Z, long szh, long szw, long H, long W,
              long C, const float *scale, const float *shift) {
    for (long h = 0; h < H; h++) {
        for (long w = 0; w < W; w++) {
            float *x = X + h * sxh + w * sxw;
            const float *z = Z + h * szh + w * szw;
            for (long c = 0; c < C; c += VW) ST(x + c, LD(x + c) + LD(z + c) * LD(scale + c) + LD(shift + c));
        }
    }
}

/* A per-sample norm's statistics over H x W pixels of C channels: stats as wino_out's
   [K, S1, S2] (zeroed here), K the first pixel. */
void norm_stats(const float *X, long H, long W, long sxh, long sxw, long C, double *stats) {
    float pivot[C] __attribute__((aligned(64))), s1[C] __attribute__((aligned(64))),
        s2[C] __attribute__((aligned(64)));
    for (long c = 0; c < C; c++) {
        pivot[c] = X[c];
        stats[c] = X[c];
        stats[C + c] = 0.0;
        stats[2 * C + c] = 0.0;
    }
    for (long h = 0; h < H; h++) {
        /* one sweep in memory order; a row's sums in fp32 (W terms), the rows' in fp64 */
        memset(s1, 0, sizeof(float) * C);
        memset(s2, 0, sizeof(float) * C);
        for (long w = 0; w < W; w++) {
            const float *x = X + h * sxh + w * sxw;
            for (long c = 0; c < C; c += VW) {
                const v8 e = LD(x + c) - LD(pivot + c);
                ST(s1 + c, LD(s1 + c) + e);
                ST(s2 + c, LD(s2 + c) + e * e);
            }
        }
        for (long c = 0; c < C; c++) {
            stats[C + c] += s1[c];
            stats[2 * C + c] += s2[c];
        }
    }
}

/* X = X * scale + shift, then ReLU if relu, in place, over H x W pixels of C channels. */
void norm_apply(float *X, long H, long W, long sxh, long sxw, long C, const float *scale,
                const float *shift, int relu) {
    for (long h = 0; h < H; h++) {
        for (long w = 0; w < W; w++) {
            float *x = X + h * sxh + w * sxw;
            for (long c = 0; c < C; c += VW) {
                const v8 y = LD(x + c) * LD(scale + c) + LD(shift + c);
                ST(x + c, relu ? RELU(y) : y);
            }
        }
    }
}

/* The shifted sums of a tap conv over a reflection-padded map: Z is (k*k*cout, H, W), each
   tap's contribution at every pixel of the unpadded map (row (a*k + b)*cout + o); Y (cout, OH,
   OW), OH = H + 2p - k + 1: y[o][i][j] = sum_ab Z[ab, o][refl(i + a - p)][refl(j + b - p)],
   refl mirroring without repeating the edge (torch's "reflect"; p < H, W). */
static inline long refl(long t, long n) { return t < 0 ? -t : (t >= n ? 2 * (n - 1) - t : t); }

void tap_sum(const float *Z, long k, long cout, long H, long W, long p, float *Y) {
    const long OH = H + 2 * p - k + 1, OW = W + 2 * p - k + 1;
    for (long o = 0; o < cout; o++) {
        for (long i = 0; i < OH; i++) {
            float *restrict y = Y + (o * OH + i) * OW;
            for (long j = 0; j < OW; j++) y[j] = 0.0f;
            for (long a = 0; a < k; a++) {
                const long r = refl(i + a - p, H);
                for (long b = 0; b < k; b++) {
                    const float *restrict z = Z + (((a * k + b) * cout + o) * H + r) * W;
                    const long off = b - p; /* column j reads z[j + off], mirrored at the ends */
                    const long lo = off < 0 ? -off : 0, hi = W - off < OW ? W - off : OW;
                    for (long j = 0; j < lo && j < OW; j++) y[j] += z[refl(j + off, W)];
                    for (long j = lo; j < hi; j++) y[j] += z[j + off];
                    for (long j = hi > lo ? hi : lo; j < OW; j++) y[j] += z[refl(j + off, W)];
                }
            }
        }
    }
}

/* The Winograd GEMMs: for each of npts points, C = A @ B with A (rows_a x K, row stride lda),
   B packed in panels of NR columns (cols_b/NR panels, each K rows of NR contiguous floats) and
   C (rows_a x cols_b, row stride ldc); point p's matrices at A + p*sa, B + p*sb, C + p*sc.
   Register tiles of MR rows x NR columns over the whole K: each output is one sum in k order,
   so a row's results depend neither on rows_a nor on the other rows. The next point's packed B
   is prefetched into L2 while this one runs: the filters (256 KB a point at 256 channels)
   stream from memory, and without the prefetch the loop ran at 2/3 of the rate it reaches on
   cached filters (measured). A's rows lie a tile's points apart (100 KB in the trunk), too
   far for the hardware's prefetcher: each panel's call fetches one row of the next block into
   L1 (2-6% less time per image, both vector widths, measured in the network). */
#define NR (2 * VW)
#define MR (VW == 16 ? 8 : 6) /* 16 or 12 accumulators: enough FMAs in flight, registers left */
#define GEMM_TILE(NAME, ROWS)                                                                  \
    static inline void NAME(const float *restrict A, long lda, const float *restrict B,       \
                            long K, float *restrict C, long ldc, const float *pf, long every,  \
                            long lines) {                                                      \
        v8 acc[ROWS][2];                                                                       \
        _Pragma("GCC unroll 16")                                                               \
        for (int r = 0; r < ROWS; r++) acc[r][0] = acc[r][1] = (v8){0};                        \
        long count = every;                                                                    \
        for (long k = 0; k < K; k++) {                                                         \
            if (--count == 0) {                                                                \
                count = every;                                                                 \
                if (lines > 0) { __builtin_prefetch(pf, 0, 2); pf += 16; lines--; }            \
            }                                                                                  \
            const v8 b0 = LD(B + k * NR), b1 = LD(B + k * NR + VW);                            \
            for (int r = 0; r < ROWS; r++) {                                                   \
                const float a = A[r * lda + k];                                                \
                acc[r][0] += a * b0;                                                           \
                acc[r][1] += a * b1;                                                           \
            }                                                                                  \
        }                                                                                      \
        _Pragma("GCC unroll 16")                                                               \
        for (int r = 0; r < ROWS; r++) {                                                       \
            ST(C + r * ldc, acc[r][0]);                                                        \
            ST(C + r * ldc + VW, acc[r][1]);                                                   \
        }                                                                                      \
    }
GEMM_TILE(gemm_tile, MR)
GEMM_TILE(gemm_quad, 4)
GEMM_TILE(gemm_row, 1)

void gemm_points(const float *A, long sa, long lda, const float *B, long sb, float *C, long sc,
                 long ldc, long npts, long rows_a, long cols_b, long K) {
    const long panels = cols_b / NR, calls = (rows_a + MR - 1) / MR * panels;
    if (calls <= 0) return;
    const long lines = (K * cols_b * 4 + 63) / 64, per_call = (lines + calls - 1) / calls;
    const long every = per_call ? (K / per_call > 0 ? K / per_call : 1) : K + 1;
    for (long p = 0; p < npts; p++) {
        const float *a = A + p * sa, *b = B + p * sb, *next = B + (p + 1) * sb;
        float *c = C + p * sc;
        long q = 0;
        for (long i = 0; i < rows_a; i += MR) {
            const long rows = rows_a - i < MR ? rows_a - i : MR;
            for (long j = 0; j < panels; j++, q++) {
                /* this call's share of the next point's lines (none after the last point) */
                long left = p + 1 < npts ? lines - q * per_call : 0;
                left = left < 0 ? 0 : (left > per_call ? per_call : left);
                const float *pf = next + q * per_call * 16, *bp = b + j * K * NR;
                if (j < MR) { /* row j of A's next block of rows (or the next point's first) */
                    const int more = i + MR < rows_a;
                    const float *na = more ? a + (i + MR + j) * lda : a + sa + j * lda;
                    if (more ? i + MR + j < rows_a : p + 1 < npts && j < rows_a)
                        for (long l = 0; l < K; l += 16) __builtin_prefetch(na + l, 0, 3);
                }
                if (rows == MR) {
                    gemm_tile(a + i * lda, lda, bp, K, c + i * ldc + j * NR, ldc, pf, every, left);
                } else { /* the last rows: fours, then ones */
                    long r = 0;
                    for (; r + 4 <= rows; r += 4)
                        gemm_quad(a + (i + r) * lda, lda, bp, K, c + (i + r) * ldc + j * NR, ldc,
                                  pf, every, r ? 0 : left);
                    for (; r < rows; r++)
                        gemm_row(a + (i + r) * lda, lda, bp, K, c + (i + r) * ldc + j * NR, ldc,
                                 pf, every, r ? 0 : left);
                }
            }
        }
    }
}

/* Direct convs (every conv of a ResNet generator outside its trunk, as the torch-free engine runs
   them): Y[oy*syh + ox*syw + co] = bias[co] + sum over taps t and input channels ci of
   X[oy*sxh + ox*sxw + off[t] + ci] * Wp[.., t*cin + ci, ..], for oy < OH, ox < OW. Strides and
   tap offsets are in floats, so one kernel runs a padded stride-1 or stride-2 conv (sxw = the
   stride times cin) and each output phase of a stride-2 transposed conv (its 1, 2 or 4 taps,
   writing every other pixel: syw = 2 * cout). Wp: cout/NR panels of K = ntaps*cin rows of NR
   floats, then, where cout leaves VW columns over, one panel of K rows of VW. Register tiles of
   CMR pixels x NR channels over the whole K, as the GEMMs: one sum in (t, ci) order per output,
   the same bits whatever the map's width. */
#define CONV_TILE(NAME, ROWS, NV)                                                              \
    static inline void NAME(const float *restrict X, long sxw, const long *off, long ntaps,    \
                            long cin, const float *restrict B, const float *bias,             \
                            float *restrict Y, long syw) {                                    \
        v8 acc[ROWS][NV];                                                                     \
        _Pragma("GCC unroll 16")                                                              \
        for (int r = 0; r < ROWS; r++)                                                        \
            for (int v = 0; v < NV; v++) acc[r][v] = bias ? LD(bias + v * VW) : (v8){0};       \
        for (long t = 0; t < ntaps; t++) {                                                    \
            const float *restrict a = X + off[t];                                             \
            for (long ci = 0; ci < cin; ci++, B += NV * VW) {                                 \
                v8 b[NV];                                                                     \
                for (int v = 0; v < NV; v++) b[v] = LD(B + v * VW);                           \
                _Pragma("GCC unroll 16")                                                      \
                for (int r = 0; r < ROWS; r++) {                                              \
                    const float x = a[r * sxw + ci];                                          \
                    for (int v = 0; v < NV; v++) acc[r][v] += x * b[v];                       \
                }                                                                             \
            }                                                                                 \
        }                                                                                     \
        _Pragma("GCC unroll 16")                                                              \
        for (int r = 0; r < ROWS; r++)                                                        \
            for (int v = 0; v < NV; v++) ST(Y + r * syw + v * VW, acc[r][v]);                 \
    }
/* taller than the GEMMs' tiles: the filters come from L2 here, and 12 x 2 vectors (24
   accumulators) ran 1.03-1.15x faster than 8 x 2 on the generator's convs with AVX-512; with
   AVX2, 6 x 2 (12 of its 16 registers) beat 4 and 5 rows (measured) */
#define CMR (VW == 16 ? 12 : 6)
CONV_TILE(conv_tile2, CMR, 2)
CONV_TILE(conv_oct2, 8, 2)
CONV_TILE(conv_quad2, 4, 2)
CONV_TILE(conv_one2, 1, 2)
CONV_TILE(conv_tile1, CMR, 1)
CONV_TILE(conv_oct1, 8, 1)
CONV_TILE(conv_quad1, 4, 1)
CONV_TILE(conv_one1, 1, 1)

/* One output row: OW pixels from x (pixel j's taps at x + j*sxw + off[t]) into y (pixel j at
   y + j*syw), panel by panel (each block of pixels running every panel while its inputs are in
   L1 was no faster, 0.78x on the 7x7: measured). */
#define CONV_PANEL(TILE, TAIL8, QUAD, ONE, B, BIAS, Y)                                         \
    {                                                                                         \
        long ox = 0;                                                                          \
        for (; ox + CMR <= OW; ox += CMR)                                                     \
            TILE(x + ox * sxw, sxw, off, ntaps, cin, B, BIAS, Y + ox * syw, syw);             \
        for (; CMR > 8 && ox + 8 <= OW; ox += 8)                                              \
            TAIL8(x + ox * sxw, sxw, off, ntaps, cin, B, BIAS, Y + ox * syw, syw);            \
        for (; ox + 4 <= OW; ox += 4)                                                         \
            QUAD(x + ox * sxw, sxw, off, ntaps, cin, B, BIAS, Y + ox * syw, syw);             \
        for (; ox < OW; ox++)                                                                 \
            ONE(x + ox * sxw, sxw, off, ntaps, cin, B, BIAS, Y + ox * syw, syw);              \
    }
static void conv_row(const float *x, long sxw, const long *off, long ntaps, long cin,
                     const float *Wp, long cout, const float *bias, float *y, long syw, long OW) {
    const long panels = cout / NR, K = ntaps * cin;
    for (long j = 0; j < panels; j++)
        CONV_PANEL(conv_tile2, conv_oct2, conv_quad2, conv_one2, Wp + j * K * NR,
                   bias ? bias + j * NR : 0, y + j * NR)
    if (cout % NR) /* the last VW channels */
        CONV_PANEL(conv_tile1, conv_oct1, conv_quad1, conv_one1, Wp + panels * K * NR,
                   bias ? bias + panels * NR : 0, y + panels * NR)
}

/* nph convs over the same input, row by row: output row oy of phase p is conv_row of input row
   oy (X + oy*sxh) with the phase's ntaps[p] taps (their offsets one after another in off) of
   cins[p] floats, its weights Wps[p], into Y + ybase[p] + oy*syh. A stride-2 transposed conv is
   four such phases; a plain conv one. Each input row is read by every phase while it is in
   cache (phase by phase over the whole map, the transposed convs streamed their input four
   times). */
void conv_taps(const float *X, long sxh, long sxw, long nph, const long *ntaps, const long *off,
               const long *cins, const float *const *Wps, long cout, const float *bias, float *Y,
               const long *ybase, long syh, long syw, long OH, long OW) {
    for (long oy = 0; oy < OH; oy++) {
        const long *o = off;
        for (long p = 0; p < nph; p++) {
            conv_row(X + oy * sxh, sxw, o, ntaps[p], cins[p], Wps[p], cout, bias,
                     Y + ybase[p] + oy * syh, syw, OW);
            o += ntaps[p];
        }
    }
}

/* A k x k conv with few outputs (pix2pix's last 7x7, ngf -> 1) on an H x W map of C channels
   (C a multiple of VW, pixels contiguous), its reflection padding p folded in: Y (cout, OH, OW)
   planes, OH = H + 2p - k + 1. Wt: (cout, k*k, C), tap (a, b) of output o at (o*k*k + a*k + b)*C.
   Each output pixel is VW partial sums, added up lane by lane at the end: where a 7x7's inputs
   all lie inside the row, over kernel rows, channel blocks, then taps (few_slide7: 1.9x the
   speed); at the edges and for other k, over taps then channel blocks, eight pixels sharing
   each weight load (few_block). Every pixel always takes the same path: deterministic. */
static inline float hsum(v8 v) {
    float s = 0.0f;
    for (int l = 0; l < VW; l++) s += v[l];
    return s;
}
#define PB 8
/* Eight output pixels at j0 (n of them real) of output row i, any k: per tap, each pixel's input
   looked up (mirrored at the edges). */
static void few_block(const float *X, long H, long W, long C, const float *wo, long k, long p,
                      long i, long j0, long n, float *y, float b0) {
    v8 acc[PB];
    for (int q = 0; q < PB; q++) acc[q] = (v8){0};
    for (long a = 0; a < k; a++) {
        const float *row = X + refl(i + a - p, H) * W * C;
        for (long b = 0; b < k; b++) {
            const float *w = wo + (a * k + b) * C;
            const float *px[PB];
            for (int q = 0; q < PB; q++) px[q] = row + refl(j0 + (q < n ? q : 0) + b - p, W) * C;
            for (long c = 0; c < C; c += VW) {
                const v8 wv = LD(w + c);
                for (int q = 0; q < PB; q++) acc[q] += LD(px[q] + c) * wv;
            }
        }
    }
    for (long q = 0; q < n; q++) y[j0 + q] = hsum(acc[q]) + b0;
}

/* SB output pixels of a 7x7 whose inputs are all inside the row (no mirroring): each input
   vector is loaded once and multiplied by the (up to) seven taps that use it, the row's seven
   weight vectors held in registers (per-pixel loads made the kernel load-bound: ~38 GFLOP/s). */
#define SB (VW == 16 ? 16 : 6)
static void few_slide7(const float *X, long W, long C, const float *wo, const long *rows,
                       long j0, float *y, float b0) {
    v8 acc[SB];
    for (int q = 0; q < SB; q++) acc[q] = (v8){0};
    for (long a = 0; a < 7; a++) {
        const float *row = X + rows[a] * W * C + (j0 - 3) * C;
        for (long c = 0; c < C; c += VW) {
            v8 wv[7];
            for (int b = 0; b < 7; b++) wv[b] = LD(wo + (a * 7 + b) * C + c);
            _Pragma("GCC unroll 32")
            for (int q = 0; q < SB + 6; q++) {
                const v8 xv = LD(row + q * C + c);
                _Pragma("GCC unroll 7")
                for (int b = 0; b < 7; b++)
                    if (q - b >= 0 && q - b < SB) acc[q - b] += xv * wv[b];
            }
        }
    }
    for (int q = 0; q < SB; q++) y[j0 + q] = hsum(acc[q]) + b0;
}

void conv_few(const float *X, long H, long W, long C, const float *Wt, long k, long cout,
              long p, const float *bias, float *Y) {
    const long OH = H + 2 * p - k + 1, OW = W + 2 * p - k + 1;
    for (long o = 0; o < cout; o++) {
        const float *wo = Wt + o * k * k * C;
        const float b0 = bias ? bias[o] : 0.0f;
        for (long i = 0; i < OH; i++) {
            float *y = Y + (o * OH + i) * OW;
            long rows[7];
            for (long a = 0; a < 7 && a < k; a++) rows[a] = refl(i + a - p, H);
            long j0 = 0;
            if (k == 7 && p == 3) { /* the edges mirrored pixel by pixel, the middle sliding */
                const long lo = 3, hi = W - 3; /* outputs whose 7 inputs lie in [0, W) */
                for (; j0 < lo; j0 += PB)
                    few_block(X, H, W, C, wo, k, p, i, j0, lo - j0 < PB ? lo - j0 : PB, y, b0);
                j0 = lo;
                for (; j0 + SB <= hi; j0 += SB) few_slide7(X, W, C, wo, rows, j0, y, b0);
            }
            for (; j0 < OW; j0 += PB)
                few_block(X, H, W, C, wo, k, p, i, j0, OW - j0 < PB ? OW - j0 : PB, y, b0);
        }
    }
}

/* Winograd filters U[a, b] = G w G^T for every (ci, co), in float64 rounded once to fp32, written
   straight into the GEMMs' layout: (N*N, cout/panel, cin, panel) (panel = cout: (N*N, cin, cout)).
   W: the 3x3 filters as (cin, 3, 3, cout); G: (N, 3) float64. Separable: for each row a of G,
   Ta = G[a] w over the filters' rows (3 x cin x cout, in L2), then every point (a, b) from it,
   so U is written once, in order. Returns 0, or -1 where the scratch cannot be had. */
int winograd_filters(const float *W, long cin, long cout, long panel, const double *G,
                     float *U) {
    const long np = cout / panel, plane = cin * cout;
    double *T = malloc(sizeof(double) * 3 * plane);
    if (!T) return -1;
    for (long a = 0; a < N; a++) {
        const double g0 = G[a * 3], g1 = G[a * 3 + 1], g2 = G[a * 3 + 2];
        for (long ci = 0; ci < cin; ci++)
            for (long j = 0; j < 3; j++) {
                const float *w = W + ci * 9 * cout + j * cout;
                double *t = T + j * plane + ci * cout;
                for (long co = 0; co < cout; co++)
                    t[co] = g0 * (double)w[co] + g1 * (double)w[3 * cout + co]
                          + g2 * (double)w[6 * cout + co];
            }
        for (long b = 0; b < N; b++) {
            const double h0 = G[b * 3], h1 = G[b * 3 + 1], h2 = G[b * 3 + 2];
            float *u = U + (a * N + b) * plane;
            for (long jp = 0; jp < np; jp++)
                for (long ci = 0; ci < cin; ci++) {
                    const double *t0 = T + ci * cout + jp * panel;
                    const double *t1 = t0 + plane, *t2 = t1 + plane;
                    for (long l = 0; l < panel; l++)
                        *u++ = (float)(t0[l] * h0 + t1[l] * h1 + t2[l] * h2);
                }
        }
    }
    free(T);
    return 0;
}

/* Reflection padding by one pixel, in place: P is (H+2) x (W+2) pixels whose interior is set. */
void reflect1(float *P, long Hp, long Wp, long sph, long spw, long C) {
    const size_t bytes = sizeof(float) * C;
    for (long h = 1; h < Hp - 1; h++) {
        float *row = P + h * sph;
        memcpy(row, row + 2 * spw, bytes);
        memcpy(row + (Wp - 1) * spw, row + (Wp - 3) * spw, bytes);
    }
    for (long w = 0; w < Wp; w++) {
        memcpy(P + w * spw, P + 2 * sph + w * spw, bytes);
        memcpy(P + (Hp - 1) * sph + w * spw, P + (Hp - 3) * sph + w * spw, bytes);
    }
}
