/* kinbi's shared C primitives, included by the samplers (actionflow_sampler.c, vector_sampler.c):
 * matrix products on packed weight panels (AVX2 + FMA register tiles, AVX-512F tiles chosen
 * at run time), the element-wise functions (exp, GELU, Mish), row softmax, LayerNorm, a spin
 * barrier for two threads, and small copies into the panel layouts. All static: each sampler
 * is one translation unit compiled on its own (kinbi/learn/native/build.py).
 *
 * Every matrix product is C (M x N) = A (M x K, row stride lda) . B + bias, with B packed as
 * ceil(N / 16) panels of K x 16 (column n of B is lane n % 16 of panel n / 16, zero-padded;
 * kinbi.learn.native.actionflow.pack_linear). AVX2: register tiles of 3 rows x 32 columns
 * (two panels; 6 x 16 for an odd last panel). AVX-512: tiles of 6 rows x 64 columns (four
 * panels), 8 x 48, 12 x 32 or 12 x 16 for the last panels, and 8 / 4 / 2 / 1-row tiles for
 * the last rows. The panels of a column block stay in L1 while the row tiles pass.
 *
 * Batch invariance. A product element is bias + sum_k A[r][k] B[k][n] as one FMA chain in k
 * order whatever its row's place in a tile (each tile only decides how many such chains run
 * side by side); element-wise functions act per lane; each row's reductions (softmax,
 * LayerNorm) have a fixed order. The AVX-512 functions do the same per-lane operations as
 * the AVX2 ones (FMA and division are correctly rounded; the sums' orders are pinned by
 * KEEP), so both instruction sets give identical results. */
#ifndef KINBI_KERNELS_H
#define KINBI_KERNELS_H
#include <immintrin.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stddef.h>
#include <string.h>

#define NR 16 /* panel width */
#define MR2 3 /* rows per two-panel AVX2 register tile */
#define MR1 6 /* rows per one-panel AVX2 register tile */
#define MAX_THREADS 2
#define MAX_K 1024 /* the largest inner dimension of a product */

enum { AVX2, AVX512 };     /* the kernels' instruction set */

#define AVX512_FN __attribute__((target("avx512f")))

static int round_up(int n, int m) { return (n + m - 1) / m * m; }
static int min_int(int a, int b) { return a < b ? a : b; }
static int max_int(int a, int b) { return a > b ? a : b; }

static const float ZEROS[4 * NR] = {0}; /* the bias of a product without one */

/* ------------------------------------------------------------------ AVX2 products */
/* Register tiles. Accumulators are named variables, not arrays: GCC keeps an indexed
 * accumulator array on the stack. */
#define LOAD_BIAS(r, v) __m256 c##r##v = _mm256_loadu_ps(bias + 8 * v)
#define FMA(r, v, w) c##r##v = _mm256_fmadd_ps(x##r, w, c##r##v)
#define BCAST(r) const __m256 x##r = _mm256_broadcast_ss(A + (size_t)r * lda + k)
#define STORE(r, v) _mm256_storeu_ps(C + (size_t)r * ldc + 8 * v, c##r##v)

/* C (3 x 32) = bias + A (3 x K) . [B0 B1] for two adjacent panels: 3 broadcasts and 4 loads
 * per 12 FMAs, 45 GFLOP/s on the 2-core EPYC this was tuned on (a 6 x 16 tile: 22; MKL at
 * these sizes: about 37). */
static void tile3x32(int K, const float *A, int lda, const float *B0, const float *B1,
                     const float *bias, float *C, int ldc) {
  LOAD_BIAS(0, 0); LOAD_BIAS(0, 1); LOAD_BIAS(0, 2); LOAD_BIAS(0, 3);
  LOAD_BIAS(1, 0); LOAD_BIAS(1, 1); LOAD_BIAS(1, 2); LOAD_BIAS(1, 3);
  LOAD_BIAS(2, 0); LOAD_BIAS(2, 1); LOAD_BIAS(2, 2); LOAD_BIAS(2, 3);
  for (int k = 0; k < K; k++) {
    const __m256 w0 = _mm256_loadu_ps(B0 + NR * k), w1 = _mm256_loadu_ps(B0 + NR * k + 8);
    const __m256 w2 = _mm256_loadu_ps(B1 + NR * k), w3 = _mm256_loadu_ps(B1 + NR * k + 8);
    BCAST(0); FMA(0, 0, w0); FMA(0, 1, w1); FMA(0, 2, w2); FMA(0, 3, w3);
    BCAST(1); FMA(1, 0, w0); FMA(1, 1, w1); FMA(1, 2, w2); FMA(1, 3, w3);
    BCAST(2); FMA(2, 0, w0); FMA(2, 1, w1); FMA(2, 2, w2); FMA(2, 3, w3);
  }
  STORE(0, 0); STORE(0, 1); STORE(0, 2); STORE(0, 3);
  STORE(1, 0); STORE(1, 1); STORE(1, 2); STORE(1, 3);
  STORE(2, 0); STORE(2, 1); STORE(2, 2); STORE(2, 3);
}

/* C (6 x 16) = bias + A (6 x K) . B for one panel. */
static void tile6x16(int K, const float *A, int lda, const float *B, const float *bias,
                     float *C, int ldc) {
  LOAD_BIAS(0, 0); LOAD_BIAS(0, 1); LOAD_BIAS(1, 0); LOAD_BIAS(1, 1);
  LOAD_BIAS(2, 0); LOAD_BIAS(2, 1); LOAD_BIAS(3, 0); LOAD_BIAS(3, 1);
  LOAD_BIAS(4, 0); LOAD_BIAS(4, 1); LOAD_BIAS(5, 0); LOAD_BIAS(5, 1);
  for (int k = 0; k < K; k++) {
    const __m256 w0 = _mm256_loadu_ps(B + NR * k), w1 = _mm256_loadu_ps(B + NR * k + 8);
    BCAST(0); FMA(0, 0, w0); FMA(0, 1, w1);
    BCAST(1); FMA(1, 0, w0); FMA(1, 1, w1);
    BCAST(2); FMA(2, 0, w0); FMA(2, 1, w1);
    BCAST(3); FMA(3, 0, w0); FMA(3, 1, w1);
    BCAST(4); FMA(4, 0, w0); FMA(4, 1, w1);
    BCAST(5); FMA(5, 0, w0); FMA(5, 1, w1);
  }
  STORE(0, 0); STORE(0, 1); STORE(1, 0); STORE(1, 1); STORE(2, 0); STORE(2, 1);
  STORE(3, 0); STORE(3, 1); STORE(4, 0); STORE(4, 1); STORE(5, 0); STORE(5, 1);
}
#undef LOAD_BIAS
#undef FMA
#undef BCAST
#undef STORE

/* A tile of mr < rows rows: through zero-padded copies of A and C (the last rows; the
 * padding rows do not touch the real rows' FMA chains). */
static void tile_partial(int rows, int cols, int mr, int K, const float *A, int lda,
                         const float *B0, const float *B1, const float *bias, float *C, int ldc) {
  float a[MR1 * MAX_K], c[MR1 * 2 * NR];
  memset(a, 0, sizeof(float) * (size_t)rows * K);
  for (int r = 0; r < mr; r++) memcpy(a + (size_t)r * K, A + (size_t)r * lda, sizeof(float) * K);
  if (cols == 2 * NR) tile3x32(K, a, K, B0, B1, bias, c, 2 * NR);
  else tile6x16(K, a, K, B0, bias, c, NR);
  for (int r = 0; r < mr; r++) memcpy(C + (size_t)r * ldc, c + r * cols, sizeof(float) * cols);
}

/* C (M x N) = A (M x K) . Bp + bias (bias padded to a multiple of 16, or NULL: zero); N is
 * rounded up to a multiple of 16 (ldc must allow for it). Panels go in pairs, each pair
 * staying in L1 while the row tiles pass; an odd last panel takes the one-panel tile. */
static void gemm_avx2(int M, int N, int K, const float *A, int lda, const float *Bp,
                      const float *bias, float *C, int ldc) {
  const int panels = (N + NR - 1) / NR;
  int p = 0;
  for (; p + 1 < panels; p += 2) {
    const float *B0 = Bp + (size_t)p * K * NR, *B1 = B0 + (size_t)K * NR;
    const float *bb = bias ? bias + p * NR : ZEROS;
    int i = 0;
    for (; i + MR2 <= M; i += MR2)
      tile3x32(K, A + (size_t)i * lda, lda, B0, B1, bb, C + (size_t)i * ldc + p * NR, ldc);
    if (i < M)
      tile_partial(MR2, 2 * NR, M - i, K, A + (size_t)i * lda, lda, B0, B1, bb,
                   C + (size_t)i * ldc + p * NR, ldc);
  }
  if (p < panels) {
    const float *B = Bp + (size_t)p * K * NR, *bb = bias ? bias + p * NR : ZEROS;
    int i = 0;
    for (; i + MR1 <= M; i += MR1)
      tile6x16(K, A + (size_t)i * lda, lda, B, bb, C + (size_t)i * ldc + p * NR, ldc);
    if (i < M)
      tile_partial(MR1, NR, M - i, K, A + (size_t)i * lda, lda, B, NULL, bb,
                   C + (size_t)i * ldc + p * NR, ldc);
  }
}

/* ------------------------------------------------------------------ AVX-512 products */
/* Tile MR x NV: C (MR x 16 NV) = bias + A (MR x K) . [NV adjacent panels, ps floats apart],
 * one zmm accumulator c<r>_<v> per row r and panel v; per k, NV panel loads and MR
 * broadcasts. The macros expand a row list ROWS<MR>(X) into X(0) ... X(MR - 1). */
#define ROWS1(X) X(0)
#define ROWS2(X) X(0) X(1)
#define ROWS4(X) ROWS2(X) X(2) X(3)
#define ROWS6(X) ROWS4(X) X(4) X(5)
#define ROWS8(X) ROWS6(X) X(6) X(7)
#define ROWS12(X) ROWS8(X) X(8) X(9) X(10) X(11)
#define ACC1(r) __m512 c##r##_0 = _mm512_loadu_ps(bias);
#define ACC2(r) ACC1(r) __m512 c##r##_1 = _mm512_loadu_ps(bias + NR);
#define ACC3(r) ACC2(r) __m512 c##r##_2 = _mm512_loadu_ps(bias + 2 * NR);
#define ACC4(r) ACC3(r) __m512 c##r##_3 = _mm512_loadu_ps(bias + 3 * NR);
#define PANELS1 const __m512 w0 = _mm512_loadu_ps(B + NR * k);
#define PANELS2 PANELS1 const __m512 w1 = _mm512_loadu_ps(B + ps + NR * k);
#define PANELS3 PANELS2 const __m512 w2 = _mm512_loadu_ps(B + 2 * ps + NR * k);
#define PANELS4 PANELS3 const __m512 w3 = _mm512_loadu_ps(B + 3 * ps + NR * k);
#define FMA1(r) const __m512 x##r = _mm512_set1_ps(A[(size_t)(r) * lda + k]); \
  c##r##_0 = _mm512_fmadd_ps(x##r, w0, c##r##_0);
#define FMA2(r) FMA1(r) c##r##_1 = _mm512_fmadd_ps(x##r, w1, c##r##_1);
#define FMA3(r) FMA2(r) c##r##_2 = _mm512_fmadd_ps(x##r, w2, c##r##_2);
#define FMA4(r) FMA3(r) c##r##_3 = _mm512_fmadd_ps(x##r, w3, c##r##_3);
#define OUT1(r) _mm512_storeu_ps(C + (size_t)(r) * ldc, c##r##_0);
#define OUT2(r) OUT1(r) _mm512_storeu_ps(C + (size_t)(r) * ldc + NR, c##r##_1);
#define OUT3(r) OUT2(r) _mm512_storeu_ps(C + (size_t)(r) * ldc + 2 * NR, c##r##_2);
#define OUT4(r) OUT3(r) _mm512_storeu_ps(C + (size_t)(r) * ldc + 3 * NR, c##r##_3);
#define TILE512(MR, NV)                                                                      \
  static AVX512_FN void tile##MR##x##NV(int K, const float *A, int lda, const float *B,      \
                                        size_t ps, const float *bias, float *C, int ldc) {   \
    (void)ps;                                                                                \
    ROWS##MR(ACC##NV)                                                                        \
    for (int k = 0; k < K; k++) { PANELS##NV ROWS##MR(FMA##NV) }                             \
    ROWS##MR(OUT##NV)                                                                        \
  }
TILE512(6, 4) TILE512(4, 4) TILE512(2, 4) TILE512(1, 4)
TILE512(8, 3) TILE512(4, 3) TILE512(2, 3) TILE512(1, 3)
TILE512(12, 2) TILE512(8, 2) TILE512(4, 2) TILE512(2, 2) TILE512(1, 2)
TILE512(12, 1) TILE512(8, 1) TILE512(4, 1) TILE512(2, 1) TILE512(1, 1)
#undef TILE512

/* All M rows against one block of NV panels: full tiles of the block's main height, then
 * the last rows in tiles of 8, 4, 2 and 1. */
#define AT(i) K, A + (size_t)(i) * lda, lda, B, ps, bias, C + (size_t)(i) * ldc, ldc
#define ROW_TILES(MAIN, NV)                                                                 \
  do {                                                                                       \
    int i = 0;                                                                               \
    for (; i + MAIN <= M; i += MAIN) tile##MAIN##x##NV(AT(i));                               \
    ROW_TAIL_8_##MAIN(NV)                                                                    \
    if (M - i >= 4) tile4x##NV(AT(i)), i += 4;                                               \
    if (M - i >= 2) tile2x##NV(AT(i)), i += 2;                                               \
    if (M - i >= 1) tile1x##NV(AT(i));                                                       \
  } while (0)
#define ROW_TAIL_8_6(NV)
#define ROW_TAIL_8_8(NV)
#define ROW_TAIL_8_12(NV) if (M - i >= 8) tile8x##NV(AT(i)), i += 8;
static AVX512_FN void rows_x4(int M, int K, const float *A, int lda, const float *B, size_t ps,
                              const float *bias, float *C, int ldc) { ROW_TILES(6, 4); }
static AVX512_FN void rows_x3(int M, int K, const float *A, int lda, const float *B, size_t ps,
                              const float *bias, float *C, int ldc) { ROW_TILES(8, 3); }
static AVX512_FN void rows_x2(int M, int K, const float *A, int lda, const float *B, size_t ps,
                              const float *bias, float *C, int ldc) { ROW_TILES(12, 2); }
static AVX512_FN void rows_x1(int M, int K, const float *A, int lda, const float *B, size_t ps,
                              const float *bias, float *C, int ldc) { ROW_TILES(12, 1); }
#undef AT
#undef ROW_TILES

/* As gemm_avx2: column blocks of four panels (the last one of 3, 2 or 1). */
static AVX512_FN void gemm_avx512(int M, int N, int K, const float *A, int lda, const float *Bp,
                                  const float *bias, float *C, int ldc) {
  const int panels = (N + NR - 1) / NR;
  const size_t ps = (size_t)K * NR;
  for (int p = 0; p < panels;) {
    const int nv = min_int(4, panels - p);
    const float *B = Bp + p * ps, *bb = bias ? bias + p * NR : ZEROS;
    float *Cp = C + p * NR;
    if (nv == 4) rows_x4(M, K, A, lda, B, ps, bb, Cp, ldc);
    else if (nv == 3) rows_x3(M, K, A, lda, B, ps, bb, Cp, ldc);
    else if (nv == 2) rows_x2(M, K, A, lda, B, ps, bb, Cp, ldc);
    else rows_x1(M, K, A, lda, B, ps, bb, Cp, ldc);
    p += nv;
  }
}

static void gemm(int isa, int M, int N, int K, const float *A, int lda, const float *Bp,
                 const float *bias, float *C, int ldc) {
  if (M <= 0) return;
  if (isa == AVX512) gemm_avx512(M, N, K, A, lda, Bp, bias, C, ldc);
  else gemm_avx2(M, N, K, A, lda, Bp, bias, C, ldc);
}

/* ------------------------------------------------------------------ elementwise */
/* Each function has an AVX2 and an AVX-512 body doing the same operations per lane. */

/* e^x for x in [-87.3, 88.3] (clamped): Cephes' expf, relative error ~1e-7. */
static inline __m256 exp256(__m256 x) {
  x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3f)), _mm256_set1_ps(88.3f));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  x = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  x = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), x);
  __m256 y = _mm256_set1_ps(1.9875691500e-4f);
  y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(1.3981999507e-3f));
  y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(8.3334519073e-3f));
  y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(4.1665795894e-2f));
  y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(1.6666665459e-1f));
  y = _mm256_fmadd_ps(y, x, _mm256_set1_ps(5.0000001201e-1f));
  y = _mm256_fmadd_ps(y, _mm256_mul_ps(x, x), _mm256_add_ps(x, _mm256_set1_ps(1.0f)));
  const __m256i e = _mm256_slli_epi32(
      _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(y, _mm256_castsi256_ps(e));
}

static inline AVX512_FN __m512 exp512(__m512 x) {
  x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-87.3f)), _mm512_set1_ps(88.3f));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  x = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
  x = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), x);
  __m512 y = _mm512_set1_ps(1.9875691500e-4f);
  y = _mm512_fmadd_ps(y, x, _mm512_set1_ps(1.3981999507e-3f));
  y = _mm512_fmadd_ps(y, x, _mm512_set1_ps(8.3334519073e-3f));
  y = _mm512_fmadd_ps(y, x, _mm512_set1_ps(4.1665795894e-2f));
  y = _mm512_fmadd_ps(y, x, _mm512_set1_ps(1.6666665459e-1f));
  y = _mm512_fmadd_ps(y, x, _mm512_set1_ps(5.0000001201e-1f));
  y = _mm512_fmadd_ps(y, _mm512_mul_ps(x, x), _mm512_add_ps(x, _mm512_set1_ps(1.0f)));
  const __m512i e = _mm512_slli_epi32(
      _mm512_add_epi32(_mm512_cvtps_epi32(n), _mm512_set1_epi32(127)), 23);
  return _mm512_mul_ps(y, _mm512_castsi512_ps(e));
}

/* GELU(x) = x/2 (1 + erf(x / sqrt 2)), erf by Abramowitz-Stegun 7.1.26, in place; n % 16 == 0 */
static void gelu_avx2(float *x, int n) {
  const __m256 half = _mm256_set1_ps(0.5f), one = _mm256_set1_ps(1.0f);
  const __m256 sign = _mm256_set1_ps(-0.0f), rs2 = _mm256_set1_ps(0.70710678118654752f);
  for (int i = 0; i < n; i += 8) {
    const __m256 v = _mm256_loadu_ps(x + i);
    const __m256 z = _mm256_mul_ps(v, rs2);
    const __m256 az = _mm256_andnot_ps(sign, z);
    const __m256 den = _mm256_fmadd_ps(_mm256_set1_ps(0.3275911f), az, one);
    const __m256 t = _mm256_div_ps(one, den);
    __m256 q = _mm256_set1_ps(1.061405429f);
    q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(-1.453152027f));
    q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(1.421413741f));
    q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(-0.284496736f));
    q = _mm256_fmadd_ps(q, t, _mm256_set1_ps(0.254829592f));
    q = _mm256_mul_ps(q, t);
    const __m256 e = exp256(_mm256_sub_ps(_mm256_setzero_ps(), _mm256_mul_ps(az, az)));
    __m256 erf = _mm256_fnmadd_ps(q, e, one);                      /* erf(|z|) */
    erf = _mm256_or_ps(erf, _mm256_and_ps(z, sign));               /* sign of z */
    _mm256_storeu_ps(x + i, _mm256_mul_ps(_mm256_mul_ps(half, v), _mm256_add_ps(one, erf)));
  }
}

static AVX512_FN void gelu_avx512(float *x, int n) {
  const __m512 half = _mm512_set1_ps(0.5f), one = _mm512_set1_ps(1.0f);
  const __m512i sign = _mm512_set1_epi32((int)0x80000000);
  const __m512 rs2 = _mm512_set1_ps(0.70710678118654752f);
  for (int i = 0; i < n; i += 16) {
    const __m512 v = _mm512_loadu_ps(x + i);
    const __m512 z = _mm512_mul_ps(v, rs2);
    const __m512 az = _mm512_castsi512_ps(_mm512_andnot_si512(sign, _mm512_castps_si512(z)));
    const __m512 den = _mm512_fmadd_ps(_mm512_set1_ps(0.3275911f), az, one);
    const __m512 t = _mm512_div_ps(one, den);
    __m512 q = _mm512_set1_ps(1.061405429f);
    q = _mm512_fmadd_ps(q, t, _mm512_set1_ps(-1.453152027f));
    q = _mm512_fmadd_ps(q, t, _mm512_set1_ps(1.421413741f));
    q = _mm512_fmadd_ps(q, t, _mm512_set1_ps(-0.284496736f));
    q = _mm512_fmadd_ps(q, t, _mm512_set1_ps(0.254829592f));
    q = _mm512_mul_ps(q, t);
    const __m512 e = exp512(_mm512_sub_ps(_mm512_setzero_ps(), _mm512_mul_ps(az, az)));
    __m512i erf = _mm512_castps_si512(_mm512_fnmadd_ps(q, e, one));         /* erf(|z|) */
    erf = _mm512_or_si512(erf, _mm512_and_si512(_mm512_castps_si512(z), sign)); /* sign */
    _mm512_storeu_ps(x + i, _mm512_mul_ps(_mm512_mul_ps(half, v),
                                          _mm512_add_ps(one, _mm512_castsi512_ps(erf))));
  }
}

static void gelu(int isa, float *x, int n) {
  if (isa == AVX512) gelu_avx512(x, n);
  else gelu_avx2(x, n);
}

/* Mish(x) = x tanh(softplus(x)) in place, n % 16 == 0: with u = e^x, tanh(log(1 + u)) =
 * u (u + 2) / (u (u + 2) + 2); x is clamped at 20 inside the ratio (where it is 1 - 4e-18). */
static void mish_avx2(float *x, int n) {
  const __m256 two = _mm256_set1_ps(2.0f), cap = _mm256_set1_ps(20.0f);
  for (int i = 0; i < n; i += 8) {
    const __m256 v = _mm256_loadu_ps(x + i);
    const __m256 u = exp256(_mm256_min_ps(v, cap));
    const __m256 m = _mm256_mul_ps(u, _mm256_add_ps(u, two));
    _mm256_storeu_ps(x + i, _mm256_mul_ps(v, _mm256_div_ps(m, _mm256_add_ps(m, two))));
  }
}

static AVX512_FN void mish_avx512(float *x, int n) {
  const __m512 two = _mm512_set1_ps(2.0f), cap = _mm512_set1_ps(20.0f);
  for (int i = 0; i < n; i += 16) {
    const __m512 v = _mm512_loadu_ps(x + i);
    const __m512 u = exp512(_mm512_min_ps(v, cap));
    const __m512 m = _mm512_mul_ps(u, _mm512_add_ps(u, two));
    _mm512_storeu_ps(x + i, _mm512_mul_ps(v, _mm512_div_ps(m, _mm512_add_ps(m, two))));
  }
}

static void mish(int isa, float *x, int n) {
  if (isa == AVX512) mish_avx512(x, n);
  else mish_avx2(x, n);
}

/* KEEP(v): an empty asm that "changes" v, so the compiler cannot reassociate a sum across
 * it (-fassociative-math lets it reorder vector adds, and it could do so differently in the
 * AVX2 and the AVX-512 copy of a reduction). */
#define KEEP(v) __asm__("" : "+x"(v))

/* The sum of 8 lanes, in the fixed order ((0 + 4) + (2 + 6)) + ((1 + 5) + (3 + 7)). */
static inline float hsum256(__m256 v) {
  __m128 a = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  KEEP(a);
  __m128 b = _mm_add_ps(a, _mm_movehl_ps(a, a));
  KEEP(b);
  return _mm_cvtss_f32(_mm_add_ss(b, _mm_shuffle_ps(b, b, 1)));
}

/* Row softmax of `rows` rows of n_pad floats (a multiple of 16), over the first n entries;
 * the rest become 0. The maximum is exact in any order; the sum adds the 8-entry blocks
 * in order into 8 lane sums, then hsum256 (both ISAs). */
static void softmax_rows_avx2(float *x, int rows, int n, int n_pad) {
  const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  for (int i = 0; i < rows; i++, x += n_pad) {
    __m256 mv = _mm256_set1_ps(-INFINITY);
    for (int j = 0; j < n; j += 8) {
      const __m256 keep = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(n - j), lanes));
      mv = _mm256_max_ps(mv, _mm256_blendv_ps(_mm256_set1_ps(-INFINITY), _mm256_loadu_ps(x + j), keep));
    }
    float lane_max[8];
    _mm256_storeu_ps(lane_max, mv);
    float m = lane_max[0];
    for (int l = 1; l < 8; l++) m = lane_max[l] > m ? lane_max[l] : m;
    mv = _mm256_set1_ps(m);
    __m256 acc = _mm256_setzero_ps();
    for (int j = 0; j < n_pad; j += 8) {
      const __m256 keep = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(n - j), lanes));
      const __m256 e = _mm256_and_ps(exp256(_mm256_sub_ps(_mm256_loadu_ps(x + j), mv)), keep);
      _mm256_storeu_ps(x + j, e);
      acc = _mm256_add_ps(acc, e);
      KEEP(acc);
    }
    const __m256 inv = _mm256_set1_ps(1.0f / hsum256(acc));
    for (int j = 0; j < n_pad; j += 8) _mm256_storeu_ps(x + j, _mm256_mul_ps(_mm256_loadu_ps(x + j), inv));
  }
}

/* One row of n_pad = 16 NV floats in NV registers (straight-line code: two rows overlap). */
static inline AVX512_FN void softmax_row_regs(float *x, int n, const int NV) {
  __m512 v[4], mv = _mm512_set1_ps(-INFINITY);
  __mmask16 keep[4];
  for (int j = 0; j < NV; j++) {
    const int left = n - 16 * j;
    keep[j] = (__mmask16)(left >= 16 ? 0xffff : left > 0 ? (1u << left) - 1 : 0);
    v[j] = _mm512_loadu_ps(x + 16 * j);
    mv = _mm512_mask_max_ps(mv, keep[j], mv, v[j]);
  }
  mv = _mm512_set1_ps(_mm512_reduce_max_ps(mv));
  __m256 acc = _mm256_setzero_ps();
  for (int j = 0; j < NV; j++) {
    v[j] = _mm512_maskz_mov_ps(keep[j], exp512(_mm512_sub_ps(v[j], mv)));
    acc = _mm256_add_ps(acc, _mm512_castps512_ps256(v[j]));
    KEEP(acc);
    acc = _mm256_add_ps(acc, _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v[j]), 1)));
    KEEP(acc);
  }
  const __m512 inv = _mm512_set1_ps(1.0f / hsum256(acc));
  for (int j = 0; j < NV; j++) _mm512_storeu_ps(x + 16 * j, _mm512_mul_ps(v[j], inv));
}

static AVX512_FN void softmax_rows_avx512(float *x, int rows, int n, int n_pad) {
  switch (n_pad) { /* rows of up to 64 entries in registers */
    case 16: for (int i = 0; i < rows; i++) softmax_row_regs(x + (size_t)i * n_pad, n, 1); return;
    case 32: for (int i = 0; i < rows; i++) softmax_row_regs(x + (size_t)i * n_pad, n, 2); return;
    case 48: for (int i = 0; i < rows; i++) softmax_row_regs(x + (size_t)i * n_pad, n, 3); return;
    case 64: for (int i = 0; i < rows; i++) softmax_row_regs(x + (size_t)i * n_pad, n, 4); return;
  }
  for (int i = 0; i < rows; i++, x += n_pad) {
    __m512 mv = _mm512_set1_ps(-INFINITY);
    for (int j = 0; j < n; j += 16) {
      const __mmask16 keep = (__mmask16)(n - j >= 16 ? 0xffff : (1u << (n - j)) - 1);
      mv = _mm512_mask_max_ps(mv, keep, mv, _mm512_loadu_ps(x + j));
    }
    mv = _mm512_set1_ps(_mm512_reduce_max_ps(mv));
    __m256 acc = _mm256_setzero_ps();
    for (int j = 0; j < n_pad; j += 16) {
      const __mmask16 keep = (__mmask16)(n - j >= 16 ? 0xffff : n > j ? (1u << (n - j)) - 1 : 0);
      const __m512 e = _mm512_maskz_mov_ps(keep, exp512(_mm512_sub_ps(_mm512_loadu_ps(x + j), mv)));
      _mm512_storeu_ps(x + j, e);
      acc = _mm256_add_ps(acc, _mm512_castps512_ps256(e));
      KEEP(acc);
      acc = _mm256_add_ps(acc, _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(e), 1)));
      KEEP(acc);
    }
    const __m512 inv = _mm512_set1_ps(1.0f / hsum256(acc));
    for (int j = 0; j < n_pad; j += 16) _mm512_storeu_ps(x + j, _mm512_mul_ps(_mm512_loadu_ps(x + j), inv));
  }
}

static void softmax_rows(int isa, float *x, int rows, int n, int n_pad) {
  if (isa == AVX512) softmax_rows_avx512(x, rows, n, n_pad);
  else softmax_rows_avx2(x, rows, n, n_pad);
}

/* x <- LayerNorm(x + y) with weight w, bias b (biased variance, eps), one row of n (n % 8
 * == 0); the sums over 8 lanes in a fixed order. */
static void add_layer_norm(float *x, const float *y, const float *w, const float *b, int n,
                           float eps) {
  __m256 acc = _mm256_setzero_ps();
  for (int j = 0; j < n; j += 8) {
    const __m256 v = _mm256_add_ps(_mm256_loadu_ps(x + j), _mm256_loadu_ps(y + j));
    _mm256_storeu_ps(x + j, v);
    acc = _mm256_add_ps(acc, v);
  }
  const float mean = hsum256(acc) / (float)n;
  const __m256 mv = _mm256_set1_ps(mean);
  acc = _mm256_setzero_ps();
  for (int j = 0; j < n; j += 8) {
    const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(x + j), mv);
    acc = _mm256_fmadd_ps(d, d, acc);
  }
  const __m256 r = _mm256_set1_ps(1.0f / sqrtf(hsum256(acc) / (float)n + eps));
  for (int j = 0; j < n; j += 8) {
    const __m256 d = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + j), mv), r);
    _mm256_storeu_ps(x + j, _mm256_fmadd_ps(d, _mm256_loadu_ps(w + j), _mm256_loadu_ps(b + j)));
  }
}

/* ------------------------------------------------------------------ barrier */
typedef struct {
  atomic_int count, sense;
  int n;
} Barrier;

static void barrier_wait(Barrier *b, int *local) {
  if (b->n == 1) return;
  const int s = !*local;
  *local = s;
  if (atomic_fetch_add(&b->count, 1) == b->n - 1) {
    atomic_store(&b->count, 0);
    atomic_store(&b->sense, s);
  } else {
    for (int spins = 0; atomic_load(&b->sense) != s;) {
      _mm_pause();
      if (++spins == 1 << 16) spins = 0, sched_yield(); /* the other thread lost its core */
    }
  }
}

/* Entries e0 .. e0 + n - 1 of a row that is split into 16-float panels vpanel floats apart
 * <- src[0 .. n) (n <= 64 where src is ZEROS): 16- and 8-float vector copies where the
 * runs are aligned to the panels, else float by float. */
static inline void put_run(float *restrict row, size_t vpanel, int e0, const float *restrict src,
                           int n) {
  while (n > 0) {
    const int lane = e0 % NR;
    float *d = row + (size_t)(e0 / NR) * vpanel + lane;
    if (lane == 0 && n >= NR) {
      _mm256_storeu_ps(d, _mm256_loadu_ps(src));
      _mm256_storeu_ps(d + 8, _mm256_loadu_ps(src + 8));
      e0 += NR, src += NR, n -= NR;
    } else if (lane % 8 == 0 && n >= 8) {
      _mm256_storeu_ps(d, _mm256_loadu_ps(src));
      e0 += 8, src += 8, n -= 8;
    } else {
      *d = *src;
      e0++, src++, n--;
    }
  }
}

/* Small copies for the preparation loops (restrict: no aliasing, so they vectorise). */
static inline void copy_scaled(float *restrict d, const float *restrict s, float a, int n) {
  for (int j = 0; j < n; j++) d[j] = s[j] * a;
}
static inline void copy_strided(float *restrict d, int stride, const float *restrict s, int n) {
  for (int j = 0; j < n; j++) d[j * stride] = s[j];
}

/* Rows [*r0, *r1) of n rows for thread `id` of `parts`. */
static void split(int n, int parts, int id, int *r0, int *r1) {
  *r0 = n * id / parts;
  *r1 = n * (id + 1) / parts;
}

#endif /* KINBI_KERNELS_H */
