/* kinbi's element-wise and row functions: exp, GELU, Mish, row softmax, LayerNorm (part of
 * kernels.h, which includes it after the products). */
#ifndef KINBI_KERNELS_ROWS_H
#define KINBI_KERNELS_ROWS_H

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

/* dst = LayerNorm(x) (biased variance, eps) of `rows` rows of n (n % 8 == 0); the sums over 8
 * lanes in a fixed order, as add_layer_norm. */
static void layer_norm(float *dst, const float *x, const float *w, const float *b, int rows,
                       int n, float eps) {
  for (int i = 0; i < rows; i++, x += n, dst += n) {
    __m256 acc = _mm256_setzero_ps();
    for (int j = 0; j < n; j += 8) acc = _mm256_add_ps(acc, _mm256_loadu_ps(x + j));
    const __m256 mv = _mm256_set1_ps(hsum256(acc) / (float)n);
    acc = _mm256_setzero_ps();
    for (int j = 0; j < n; j += 8) {
      const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(x + j), mv);
      acc = _mm256_fmadd_ps(d, d, acc);
    }
    const __m256 r = _mm256_set1_ps(1.0f / sqrtf(hsum256(acc) / (float)n + eps));
    for (int j = 0; j < n; j += 8) {
      const __m256 d = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + j), mv), r);
      _mm256_storeu_ps(dst + j, _mm256_fmadd_ps(d, _mm256_loadu_ps(w + j), _mm256_loadu_ps(b + j)));
    }
  }
}

#endif /* KINBI_KERNELS_ROWS_H */
