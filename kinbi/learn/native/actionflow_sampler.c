/* ActionFlow's flow sampler in one call: all K Euler steps of one chunk (batch 1, float32,
 * x86-64 with AVX2 and FMA), on one thread or split over two.
 *
 * It computes what kinbi.learn.policies.actionflow._Step computes K times, with the same
 * weights (packed by kinbi/learn/native/actionflow.py): tokens s = s_fixed + t_emb[k], the
 * encoder of IPA blocks (kinbi.learn.nets.ipa), the linear head and the Euler update of
 * eq. 8.15, p <- p + R u_p dt, R <- R Exp(u_r dt). For noIPA (ATTENTION = MHA) the blocks
 * use plain multi-head attention and the action tokens add the pose embedding
 * MLP(10 p, R) = W2 Mish(W1 [10 p, vec R] + b1) + b2 every step. Differences from the torch path are
 * float32 rounding only (other summation orders; erf as Abramowitz-Stegun 7.1.26, |error|
 * < 1.5e-7, as ATen's vectorised erf).
 *
 * Every matrix product is C (M x N) = A (M x K, row stride lda) . B + bias, with B packed as
 * ceil(N / 16) panels of K x 16 (column n of B is lane n % 16 of panel n / 16, zero-padded):
 * register tiles of 3 rows x 32 columns (two panels; 6 x 16 for an odd last panel), the
 * panels staying in L1 across the row tiles.
 * Attention is two such products per head: logits = [q_aug] . [k_aug]^T with the keys
 * packed as panels, and o = softmax(logits) . [v_aug] with the values packed likewise.
 *
 * Two threads split the tokens: each computes the input projection, world points and
 * augmented queries / keys / values of its half, waits at a barrier, then attends with its
 * half of the queries and runs the rest of the block on those rows. Per step that is one
 * barrier per block and one after the Euler update; keys, values and queries alternate
 * between two buffers so a block never overwrites what the other thread still reads. */
#include <immintrin.h>
#include <math.h>
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stddef.h>
#include <string.h>

#define NR 16 /* panel width */
#define MR2 3 /* rows per two-panel register tile */
#define MR1 6 /* rows per one-panel register tile */
#define MAX_LAYERS 16
#define MAX_HEADS 16
#define MAX_THREADS 2
#define W_PER_LAYER 12
#define POSE_IN 12 /* noIPA's pose embedding input: scaled position (3), R row-major (9) */

enum { D_EMB, HEADS, HEAD_DIM, QK_POINTS, V_POINTS, D_FF, LAYERS, N_ACT, N_TOK, STEPS, ATTENTION,
       N_DIMS };
enum { IPA, MHA }; /* ActionFlow's Invariant Point Attention; noIPA's plain attention */

static int round_up(int n, int m) { return (n + m - 1) / m * m; }

/* ------------------------------------------------------------------ products */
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

#define MAX_K 1024

/* A tile of mr < rows rows: through zero-padded copies of A and C (rare: the last rows). */
static void tile_partial(int rows, int cols, int mr, int K, const float *A, int lda,
                         const float *B0, const float *B1, const float *bias, float *C, int ldc) {
  float a[MR1 * MAX_K], c[MR1 * 2 * NR];
  memset(a, 0, sizeof(float) * (size_t)rows * K);
  for (int r = 0; r < mr; r++) memcpy(a + (size_t)r * K, A + (size_t)r * lda, sizeof(float) * K);
  if (cols == 2 * NR) tile3x32(K, a, K, B0, B1, bias, c, 2 * NR);
  else tile6x16(K, a, K, B0, bias, c, NR);
  for (int r = 0; r < mr; r++) memcpy(C + (size_t)r * ldc, c + r * cols, sizeof(float) * cols);
}

static const float ZEROS[2 * NR] = {0};

/* C (M x N) = A (M x K) . Bp + bias (bias padded to a multiple of 16, or NULL: zero); N is
 * rounded up to a multiple of 16 (ldc must allow for it). Panels go in pairs, each pair
 * staying in L1 while the row tiles pass; an odd last panel takes the one-panel tile. */
static void gemm(int M, int N, int K, const float *A, int lda, const float *Bp,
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

/* ------------------------------------------------------------------ elementwise */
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

/* GELU(x) = x/2 (1 + erf(x / sqrt 2)), erf by Abramowitz-Stegun 7.1.26, in place; n % 8 == 0 */
static void gelu(float *x, int n) {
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

/* Mish(x) = x tanh(softplus(x)) in place, n % 8 == 0: with u = e^x, tanh(log(1 + u)) =
 * u (u + 2) / (u (u + 2) + 2); x is clamped at 20 inside the ratio (where it is 1 - 4e-18). */
static void mish(float *x, int n) {
  const __m256 two = _mm256_set1_ps(2.0f), cap = _mm256_set1_ps(20.0f);
  for (int i = 0; i < n; i += 8) {
    const __m256 v = _mm256_loadu_ps(x + i);
    const __m256 u = exp256(_mm256_min_ps(v, cap));
    const __m256 m = _mm256_mul_ps(u, _mm256_add_ps(u, two));
    _mm256_storeu_ps(x + i, _mm256_mul_ps(v, _mm256_div_ps(m, _mm256_add_ps(m, two))));
  }
}

/* Row softmax over the first n of n_pad (a multiple of 8) entries; the rest become 0. */
static void softmax_row(float *x, int n, int n_pad) {
  float m = x[0];
  for (int j = 1; j < n; j++) m = x[j] > m ? x[j] : m;
  for (int j = n; j < n_pad; j++) x[j] = -INFINITY;
  const __m256 mv = _mm256_set1_ps(m);
  __m256 acc = _mm256_setzero_ps();
  for (int j = 0; j < n_pad; j += 8) {
    __m256 e = exp256(_mm256_sub_ps(_mm256_loadu_ps(x + j), mv));
    _mm256_storeu_ps(x + j, e);
  }
  for (int j = n; j < n_pad; j++) x[j] = 0.0f;
  for (int j = 0; j < n_pad; j += 8) acc = _mm256_add_ps(acc, _mm256_loadu_ps(x + j));
  float s[8];
  _mm256_storeu_ps(s, acc);
  const __m256 inv = _mm256_set1_ps(1.0f / (s[0] + s[1] + s[2] + s[3] + s[4] + s[5] + s[6] + s[7]));
  for (int j = 0; j < n_pad; j += 8) _mm256_storeu_ps(x + j, _mm256_mul_ps(_mm256_loadu_ps(x + j), inv));
}

/* x <- LayerNorm(x + y) with weight w, bias b (biased variance, eps), one row of n. */
static void add_layer_norm(float *x, const float *y, const float *w, const float *b, int n,
                           float eps) {
  float mean = 0.0f, var = 0.0f;
  for (int j = 0; j < n; j++) x[j] += y[j], mean += x[j];
  mean /= (float)n;
  for (int j = 0; j < n; j++) { const float d = x[j] - mean; var += d * d; }
  const float r = 1.0f / sqrtf(var / (float)n + eps);
  for (int j = 0; j < n; j++) x[j] = (x[j] - mean) * r * w[j] + b[j];
}

/* Exp of a rotation vector (Rodrigues, as kinbi.learn.lie_torch.so3_exp), row-major 3x3. */
static void so3_exp(const float w[3], float E[9]) {
  const float t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  float A, B;
  if (t2 < 1e-6f) {
    A = 1.0f - t2 / 6.0f + t2 * t2 / 120.0f;
    B = 0.5f - t2 / 24.0f + t2 * t2 / 720.0f;
  } else {
    const float t = sqrtf(t2), h = 0.5f * t, sh = sinf(h) / h;
    A = sinf(t) / t;
    B = 0.5f * sh * sh;
  }
  const float K[9] = {0, -w[2], w[1], w[2], 0, -w[0], -w[1], w[0], 0};
  for (int i = 0; i < 3; i++)
    for (int j = 0; j < 3; j++) {
      float kk = 0.0f;
      for (int m = 0; m < 3; m++) kk += K[3 * i + m] * K[3 * m + j];
      E[3 * i + j] = (i == j) + A * K[3 * i + j] + B * kk;
    }
}

/* Unit wxyz quaternion with w >= 0 of a rotation matrix: Shepperd's method, as
 * kinbi.learn.lie_torch.matrix_to_quat (the candidate with the largest 4 q_k^2, normalised). */
static void matrix_to_quat(const float R[9], float q[4]) {
  const float m00 = R[0], m01 = R[1], m02 = R[2], m10 = R[3], m11 = R[4], m12 = R[5];
  const float m20 = R[6], m21 = R[7], m22 = R[8];
  const float sq[4] = {1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                       1 - m00 - m11 + m22};
  const float cand[4][4] = {{sq[0], m21 - m12, m02 - m20, m10 - m01},
                            {m21 - m12, sq[1], m10 + m01, m02 + m20},
                            {m02 - m20, m10 + m01, sq[2], m21 + m12},
                            {m10 - m01, m02 + m20, m21 + m12, sq[3]}};
  int best = 0;
  for (int k = 1; k < 4; k++)
    if (sq[k] > sq[best]) best = k;
  const float *c = cand[best];
  float n = sqrtf(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3]);
  if (c[0] < 0) n = -n;
  for (int k = 0; k < 4; k++) q[k] = c[k] / n;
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

/* ------------------------------------------------------------------ model */
typedef struct {
  const float *w_in, *b_in, *w_out, *b_out, *ln1_w, *ln1_b, *w1, *b1, *w2, *b2, *ln2_w, *ln2_b;
} Layer;

typedef struct {
  /* sizes */
  int D, H, C, P, V, FF, L, n_act, n_tok, K, attention;
  int F_in, F_out, E, Ev, Ev_pad, n_pad, M;
  float a, ln_eps, norm_eps, length_scale;
  float c[MAX_LAYERS][MAX_HEADS];
  Layer layer[MAX_LAYERS];
  const float *w_head, *b_head;
  const float *pose_w1, *pose_b1, *pose_w2, *pose_b2; /* MHA only */
  /* chunk inputs */
  const float *s_fixed, *R_obs, *p_obs, *base0, *time0, *t_emb, *dt;
  float *p_act, *R_act, *chunk;
  /* workspace */
  float *s, *frame_R, *frame_p, *proj, *world, *qa[2], *kp[2], *vp[2], *logits, *o, *x, *ao, *h, *y, *out, *pose;
  Barrier barrier;
  int threads;
} Sampler;

typedef struct {
  Sampler *S;
  int id;
} Job;

/* Rows [r0, r1) of the tokens: projection to world points and augmented q / k / v of layer l
 * (its proj rows already computed) into buffer `buf`. */
static void prepare_attention(Sampler *S, int l, int buf, int r0, int r1) {
  const int H = S->H, C = S->C, P = S->P, V = S->V, M = S->M, E = S->E, HC = H * C;
  const int HP = H * P;
  float *qa = S->qa[buf], *kp = S->kp[buf], *vp = S->vp[buf];
  for (int i = r0; i < r1; i++) {
    const float *pr = S->proj + (size_t)i * S->F_in, *pts = pr + 3 * HC;
    const float *R = S->frame_R + 9 * i, *p = S->frame_p + 3 * i;
    float *w = S->world + (size_t)i * 3 * M; /* (3, M): R x + p */
    for (int x = 0; x < 3; x++)
      for (int m = 0; m < M; m++)
        w[x * M + m] = R[3 * x] * pts[m] + R[3 * x + 1] * pts[M + m] + R[3 * x + 2] * pts[2 * M + m] + p[x];
    const int lane = i % NR, panel = i / NR;
    for (int h = 0; h < H; h++) {
      const float ch = S->c[l][h];
      float *q = qa + ((size_t)h * S->n_tok + i) * E;
      float krow[MAX_K], vrow[MAX_K]; /* this token's k_aug and v_aug (v zero-padded) */
      float k2 = 0.0f;
      for (int c = 0; c < C; c++) {
        q[c] = pr[h * C + c] * S->a;
        krow[c] = pr[HC + h * C + c];
        vrow[c] = pr[2 * HC + h * C + c];
      }
      for (int x = 0; x < 3; x++)
        for (int j = 0; j < P; j++) {
          const float qw = w[x * M + h * P + j], kw = w[x * M + HP + h * P + j];
          q[C + x * P + j] = 2.0f * ch * qw;
          krow[C + x * P + j] = kw;
          k2 += kw * kw;
        }
      q[C + 3 * P] = -ch;
      krow[C + 3 * P] = k2;
      for (int x = 0; x < 3; x++)
        for (int j = 0; j < V; j++) vrow[C + x * V + j] = w[x * M + 2 * HP + h * V + j];
      for (int ev = S->Ev; ev < S->Ev_pad; ev++) vrow[ev] = 0.0f;
      /* keys: lane i of panel i / 16, one value per row e; values: 16-wide runs per panel */
      float *kk = kp + ((size_t)h * (S->n_pad / NR) + panel) * E * NR + lane;
      for (int e = 0; e < E; e++) kk[e * NR] = krow[e];
      float *vv = vp + (size_t)h * (S->Ev_pad / NR) * S->n_tok * NR + (size_t)i * NR;
      for (int b = 0; b < S->Ev_pad / NR; b++)
        memcpy(vv + (size_t)b * S->n_tok * NR, vrow + b * NR, NR * sizeof(float));
    }
  }
}

/* Rows [r0, r1): plain multi-head q (scaled by a = 1/sqrt(C)), k, v of layer l into `buf`. */
static void prepare_mha(Sampler *S, int buf, int r0, int r1) {
  const int H = S->H, C = S->C, E = S->E, HC = H * C;
  for (int i = r0; i < r1; i++) {
    const float *pr = S->proj + (size_t)i * S->F_in;
    const int lane = i % NR, panel = i / NR;
    for (int h = 0; h < H; h++) {
      float *q = S->qa[buf] + ((size_t)h * S->n_tok + i) * E;
      float *kk = S->kp[buf] + ((size_t)h * (S->n_pad / NR) + panel) * E * NR + lane;
      float *vv = S->vp[buf] + (size_t)h * (S->Ev_pad / NR) * S->n_tok * NR + (size_t)i * NR;
      for (int c = 0; c < C; c++) {
        q[c] = pr[h * C + c] * S->a;
        kk[c * NR] = pr[HC + h * C + c];
        vv[(size_t)(c / NR) * S->n_tok * NR + c % NR] = pr[2 * HC + h * C + c];
      }
    }
  }
}

/* One head's output points o (3 x V, coordinate-major, world frame) into the token's frame
 * (R, p): l = R^T (o - p) as rows l0, l1, l2 (V each), and their norms sqrt(|l|^2 + eps). */
static void to_local(const float *restrict o, int V, const float *restrict R,
                     const float *restrict p, float eps, float *restrict l0,
                     float *restrict l1, float *restrict l2, float *restrict norm) {
  for (int j = 0; j < V; j++) {
    const float d0 = o[j] - p[0], d1 = o[V + j] - p[1], d2 = o[2 * V + j] - p[2];
    const float a = R[0] * d0 + R[3] * d1 + R[6] * d2, b = R[1] * d0 + R[4] * d1 + R[7] * d2;
    const float c = R[2] * d0 + R[5] * d1 + R[8] * d2;
    l0[j] = a, l1[j] = b, l2[j] = c;
    norm[j] = sqrtf(a * a + b * b + c * c + eps);
  }
}

/* Rows [r0, r1) as queries: attention, output points back in each token's frame, to_out,
 * residual + LayerNorm, MLP, residual + LayerNorm (s rows updated in place). */
static void attend_and_update(Sampler *S, int l, int buf, int r0, int r1) {
  const int H = S->H, C = S->C, V = S->V, HC = H * C, HV = H * V, n = r1 - r0;
  const int Ev_pad = S->Ev_pad, n_pad = S->n_pad;
  const Layer *Ly = &S->layer[l];
  if (n <= 0) return;
  for (int h = 0; h < H; h++) {
    float *lg = S->logits + (size_t)r0 * n_pad;
    gemm(n, n_pad, S->E, S->qa[buf] + ((size_t)h * S->n_tok + r0) * S->E, S->E,
         S->kp[buf] + (size_t)h * (n_pad / NR) * S->E * NR, NULL, lg, n_pad);
    for (int i = 0; i < n; i++) softmax_row(lg + (size_t)i * n_pad, S->n_tok, n_pad);
    gemm(n, Ev_pad, S->n_tok, lg, n_pad, S->vp[buf] + (size_t)h * (Ev_pad / NR) * S->n_tok * NR,
         NULL, S->o + ((size_t)r0 * H + h) * Ev_pad, H * Ev_pad);
  }
  for (int i = r0; i < r1; i++) {
    const float *o = S->o + (size_t)i * H * Ev_pad, *R = S->frame_R + 9 * i, *p = S->frame_p + 3 * i;
    float *X = S->x + (size_t)i * S->F_out;
    for (int h = 0; h < H; h++)
      for (int c = 0; c < C; c++) X[h * C + c] = o[h * Ev_pad + c];
    if (S->attention == MHA) continue;
    float *loc = X + HC, *norm = X + HC + 3 * HV;
    for (int h = 0; h < H; h++) {
      float *l0 = loc + h * V;
      to_local(o + h * Ev_pad + C, V, R, p, S->norm_eps, l0, l0 + HV, l0 + 2 * HV, norm + h * V);
    }
  }
  const int D = S->D, FF = S->FF;
  float *s = S->s + (size_t)r0 * D;
  gemm(n, D, S->F_out, S->x + (size_t)r0 * S->F_out, S->F_out, Ly->w_out, Ly->b_out,
       S->ao + (size_t)r0 * D, D);
  for (int i = 0; i < n; i++)
    add_layer_norm(s + (size_t)i * D, S->ao + (size_t)(r0 + i) * D, Ly->ln1_w, Ly->ln1_b, D, S->ln_eps);
  float *hb = S->h + (size_t)r0 * FF;
  gemm(n, FF, D, s, D, Ly->w1, Ly->b1, hb, FF);
  gelu(hb, n * FF);
  gemm(n, D, FF, hb, FF, Ly->w2, Ly->b2, S->y + (size_t)r0 * D, D);
  for (int i = 0; i < n; i++)
    add_layer_norm(s + (size_t)i * D, S->y + (size_t)(r0 + i) * D, Ly->ln2_w, Ly->ln2_b, D, S->ln_eps);
}

static void split(int n, int parts, int id, int *r0, int *r1) {
  *r0 = n * id / parts;
  *r1 = n * (id + 1) / parts;
}

static void *run(void *arg) {
  const Job *job = arg;
  Sampler *S = job->S;
  const int id = job->id, D = S->D, F_in = S->F_in;
  int sense = 0, t0, t1, a0, a1;
  split(S->n_tok, S->threads, id, &t0, &t1);
  split(S->n_act, S->threads, id, &a0, &a1);
  for (int k = 0; k < S->K; k++) {
    for (int i = t0; i < t1; i++) {
      for (int j = 0; j < D; j++) S->s[(size_t)i * D + j] = S->s_fixed[(size_t)i * D + j] + S->t_emb[(size_t)k * D + j];
      if (S->attention == IPA) /* the first projection: its fixed part plus its time part */
        for (int j = 0; j < F_in; j++)
          S->proj[(size_t)i * F_in + j] = S->base0[(size_t)i * F_in + j] + S->time0[(size_t)k * F_in + j];
    }
    const int p1 = t1 < S->n_act ? t1 : S->n_act; /* this thread's action tokens [t0, p1) */
    if (S->attention == MHA && p1 > t0) { /* s += MLP(10 p, R) for the action tokens */
      float *in = S->pose + (size_t)t0 * POSE_IN, *hid = S->h + (size_t)t0 * D;
      for (int i = t0; i < p1; i++) {
        float *row = S->pose + (size_t)i * POSE_IN;
        memcpy(row, S->frame_p + 3 * i, 3 * sizeof(float));
        memcpy(row + 3, S->frame_R + 9 * i, 9 * sizeof(float));
      }
      gemm(p1 - t0, D, POSE_IN, in, POSE_IN, S->pose_w1, S->pose_b1, hid, D);
      mish(hid, (p1 - t0) * D);
      gemm(p1 - t0, D, D, hid, D, S->pose_w2, S->pose_b2, S->y + (size_t)t0 * D, D);
      for (int i = t0; i < p1; i++)
        for (int j = 0; j < D; j++) S->s[(size_t)i * D + j] += S->y[(size_t)i * D + j];
    }
    for (int l = 0; l < S->L; l++) {
      const int buf = (k * S->L + l) & 1, last = l == S->L - 1;
      if (l > 0 || S->attention == MHA)
        gemm(t1 - t0, F_in, D, S->s + (size_t)t0 * D, D, S->layer[l].w_in, S->layer[l].b_in,
             S->proj + (size_t)t0 * F_in, F_in);
      if (S->attention == IPA) prepare_attention(S, l, buf, t0, t1);
      else prepare_mha(S, buf, t0, t1);
      barrier_wait(&S->barrier, &sense);
      if (last) attend_and_update(S, l, buf, a0, a1);
      else attend_and_update(S, l, buf, t0, t1);
    }
    /* head and Euler update of this thread's action tokens */
    if (a1 > a0)
      gemm(a1 - a0, NR, D, S->s + (size_t)a0 * D, D, S->w_head, S->b_head, S->out + (size_t)a0 * NR, NR);
    const float dt = S->dt[k];
    for (int i = a0; i < a1; i++) {
      const float *u = S->out + (size_t)i * NR;
      float *R = S->R_act + 9 * i, *p = S->p_act + 3 * i, E[9], Rn[9];
      const float w[3] = {u[3] * dt, u[4] * dt, u[5] * dt};
      for (int x = 0; x < 3; x++) p[x] += (R[3 * x] * u[0] + R[3 * x + 1] * u[1] + R[3 * x + 2] * u[2]) * dt;
      so3_exp(w, E);
      for (int x = 0; x < 3; x++)
        for (int y = 0; y < 3; y++)
          Rn[3 * x + y] = R[3 * x] * E[y] + R[3 * x + 1] * E[3 + y] + R[3 * x + 2] * E[6 + y];
      memcpy(R, Rn, sizeof Rn);
      memcpy(S->frame_R + 9 * i, Rn, sizeof Rn);
      for (int x = 0; x < 3; x++) S->frame_p[3 * i + x] = S->length_scale * p[x];
      if (k == S->K - 1) { /* the chunk row: p, wxyz (w >= 0), gripper clipped to [-1, 1] */
        float *row = S->chunk + 8 * i;
        memcpy(row, p, 3 * sizeof(float));
        matrix_to_quat(Rn, row + 3);
        row[7] = u[6] < -1.0f ? -1.0f : u[6] > 1.0f ? 1.0f : u[6];
      }
    }
    barrier_wait(&S->barrier, &sense);
  }
  return NULL;
}

/* ------------------------------------------------------------------ API */
static size_t layout(Sampler *S, float *ws) {
  /* sizes derived from dims; returns the floats needed, assigning pointers when ws != NULL */
  size_t off = 0;
#define TAKE(ptr, count)                                \
  do {                                                  \
    if (ws) (ptr) = ws + off;                           \
    off += (size_t)round_up((int)(count), 16);          \
  } while (0)
  const int T = S->n_tok;
  TAKE(S->s, T * S->D);
  TAKE(S->frame_R, T * 9);
  TAKE(S->frame_p, T * 3);
  TAKE(S->proj, T * S->F_in);
  TAKE(S->world, T * 3 * S->M);
  for (int b = 0; b < 2; b++) {
    TAKE(S->qa[b], S->H * T * S->E);
    TAKE(S->kp[b], S->H * S->n_pad * S->E);
    TAKE(S->vp[b], S->H * S->Ev_pad * T);
  }
  TAKE(S->logits, T * S->n_pad);
  TAKE(S->o, T * S->H * S->Ev_pad);
  TAKE(S->x, T * S->F_out);
  TAKE(S->ao, T * S->D);
  TAKE(S->h, T * S->FF);
  TAKE(S->y, T * S->D);
  TAKE(S->out, T * NR);
  TAKE(S->pose, T * POSE_IN);
#undef TAKE
  return off;
}

static int setup(Sampler *S, const int *dims) {
  S->D = dims[D_EMB], S->H = dims[HEADS], S->C = dims[HEAD_DIM], S->P = dims[QK_POINTS];
  S->V = dims[V_POINTS], S->FF = dims[D_FF], S->L = dims[LAYERS], S->n_act = dims[N_ACT];
  S->n_tok = dims[N_TOK], S->K = dims[STEPS], S->attention = dims[ATTENTION];
  if (S->L < 1 || S->L > MAX_LAYERS || S->H < 1 || S->H > MAX_HEADS || S->D % NR || S->FF % NR ||
      S->D != S->H * S->C || S->n_act < 1 || S->n_act > S->n_tok || S->K < 1)
    return -1;
  if (S->attention != IPA && S->attention != MHA) return -1;
  if (S->attention == MHA) S->P = S->V = 0; /* no points: q, k, v and the output are C wide */
  S->M = S->H * (2 * S->P + S->V);
  S->F_in = 3 * S->H * S->C + 3 * S->M;
  S->F_out = S->H * (S->C + 4 * S->V);
  S->E = S->attention == IPA ? S->C + 3 * S->P + 1 : S->C;
  S->Ev = S->C + 3 * S->V;
  S->Ev_pad = round_up(S->Ev, NR);
  S->n_pad = round_up(S->n_tok, NR);
  if (S->F_in % NR || S->D > MAX_K || S->FF > MAX_K || S->F_out > MAX_K || S->E > MAX_K ||
      S->Ev_pad > MAX_K ||
      S->n_tok > MAX_K)
    return -1;
  return 0;
}

/* Floats of workspace for these dims (zero-filled by the caller once; -1: unsupported). */
long kinbi_af_workspace(const int *dims) {
  Sampler S;
  if (setup(&S, dims)) return -1;
  return (long)layout(&S, NULL);
}

/* One chunk. dims: N_DIMS ints; consts: a, ln_eps, norm_eps, length_scale, then c (L x H);
 * weights: W_PER_LAYER pointers per layer, the head's two, and for MHA the pose
 * embedding's four (W1 packed, b1, W2 packed, b2); base0 / time0: IPA only (NULL for MHA);
 * p_act (n_act x 3), R_act
 * (n_act x 9): the initial action poses, replaced by the final ones; chunk (n_act x 8): the
 * final poses as position, wxyz quaternion and the last gripper prediction clipped to
 * [-1, 1]. Returns 0, or -1 for unsupported dims. */
int kinbi_af_sample(const int *dims, const float *consts, const float *const *weights,
                    const float *s_fixed, const float *R_obs, const float *p_obs,
                    const float *base0, const float *time0, const float *t_emb, const float *dt,
                    float *p_act, float *R_act, float *chunk, float *workspace, int threads) {
  Sampler S;
  if (setup(&S, dims)) return -1;
  layout(&S, workspace);
  S.a = consts[0], S.ln_eps = consts[1], S.norm_eps = consts[2], S.length_scale = consts[3];
  for (int l = 0; l < S.L; l++) {
    for (int h = 0; h < S.H; h++) S.c[l][h] = consts[4 + l * S.H + h];
    const float *const *w = weights + W_PER_LAYER * l;
    S.layer[l] = (Layer){w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7], w[8], w[9], w[10], w[11]};
  }
  const float *const *w = weights + W_PER_LAYER * S.L;
  S.w_head = w[0], S.b_head = w[1];
  if (S.attention == MHA) S.pose_w1 = w[2], S.pose_b1 = w[3], S.pose_w2 = w[4], S.pose_b2 = w[5];
  S.s_fixed = s_fixed, S.R_obs = R_obs, S.p_obs = p_obs, S.base0 = base0, S.time0 = time0;
  S.t_emb = t_emb, S.dt = dt, S.p_act = p_act, S.R_act = R_act, S.chunk = chunk;
  const int n_obs = S.n_tok - S.n_act;
  for (int i = 0; i < S.n_act; i++) {
    memcpy(S.frame_R + 9 * i, R_act + 9 * i, 9 * sizeof(float));
    for (int x = 0; x < 3; x++) S.frame_p[3 * i + x] = S.length_scale * p_act[3 * i + x];
  }
  memcpy(S.frame_R + 9 * S.n_act, R_obs, (size_t)n_obs * 9 * sizeof(float));
  memcpy(S.frame_p + 3 * S.n_act, p_obs, (size_t)n_obs * 3 * sizeof(float));
  S.threads = threads < 1 ? 1 : threads > MAX_THREADS ? MAX_THREADS : threads;
  atomic_init(&S.barrier.count, 0);
  atomic_init(&S.barrier.sense, 0);
  S.barrier.n = S.threads;
  Job jobs[MAX_THREADS];
  pthread_t helper;
  int helper_started = 0;
  for (int t = 0; t < S.threads; t++) jobs[t] = (Job){&S, t};
  if (S.threads == 2) {
    if (pthread_create(&helper, NULL, run, &jobs[1]) == 0) helper_started = 1;
    else S.threads = 1, S.barrier.n = 1;
  }
  run(&jobs[0]);
  if (helper_started) pthread_join(helper, NULL);
  return 0;
}
