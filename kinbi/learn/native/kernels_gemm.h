/* kinbi's matrix products on packed weight panels (part of kernels.h, which includes it
 * after its constants and helpers; see kernels.h for the layout and the tiles). */
#ifndef KINBI_KERNELS_GEMM_H
#define KINBI_KERNELS_GEMM_H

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

#endif /* KINBI_KERNELS_GEMM_H */
