/* Diffusion Policy's and Flow Matching's sampler in one call: all K steps of the chunks of B
 * scenes (float32, x86-64 with AVX2 and FMA; AVX-512F products chosen at run time), on one
 * thread or split over two.
 *
 * It computes what DiffusionPolicy.sample_with / FlowMatchingPolicy.sample_with
 * (kinbi.learn.policies.diffusion, .flow_matching) compute with the per-scene step
 * (kinbi.learn.nets.transformer.ConditionalTransformer.decode_per_scene), on
 * the same weights (packed by kinbi/learn/native/vector.py):
 * - once per chunk, the observation tokens e = W2 Mish(W1 obs + b1) + b2 + cond_pos[1:] and
 *   every decoder layer's cross-attention keys and values of them, [k v] = W_kv e + b_kv;
 *   the time token's keys and values of every step come precomputed (time_kv: they depend
 *   on the weights alone);
 * - per step, x = W_a a + b_a + action_pos, then per pre-norm decoder layer
 *   x += SelfAttn(LN1 x) (causal), x += CrossAttn(LN2 x; [time token, observation tokens]),
 *   x += W2 GELU(W1 LN3 x + b1) + b2; the output u = W_h LN(x) + b_h;
 * - the update (dims[UPDATE]): Flow Matching's Euler step a <- a + u dt_k (EULER), or
 *   Diffusion Policy's DDIM step with the clamp (DDIM, kinbi.learn.schedules.ddim_step):
 *   a0 = clamp((a - s1 u) / st, +-clip), u' = (a - st a0) / s1c, a <- stau a0 + s1tau u',
 *   from the step's coefficients (sqrt(1 - ab_t), sqrt(ab_t), sqrt(max(1 - ab_t, 1e-12)),
 *   sqrt(ab_tau), sqrt(1 - ab_tau)), computed in float32 by the caller as torch does, and
 *   the update's products and sums rounded one by one as torch rounds them.
 * Differences from the torch path are float32 rounding only (other summation orders; erf
 * as Abramowitz-Stegun 7.1.26; the queries scaled by 1 / sqrt(C) before their dot products
 * rather than the logits after; subnormal values flushed to zero during the call).
 *
 * The primitives (products on packed panels, exp, GELU, Mish, softmax, the barrier) are
 * kernels.h's, shared with the ActionFlow sampler. Rows are scene-major: action row
 * r = b T_p + i for token i of scene b of a group, observation row b T_o + j. Every linear
 * layer is one product over the group's rows (groups of G scenes: by default as many as fit
 * GROUP_FLOATS floats of workspace); attention is two products per scene and head on keys
 * and values packed as panels, as in the ActionFlow sampler. The time token's key and value
 * change every step and are shared by all scenes, so they are not packed (two threads
 * would write one panel): its logit is one FMA chain in the products' order, its value
 * added after the product of the observation tokens' values.
 *
 * Batch invariance, as in kernels.h: every value is computed by the same float operations
 * whatever the batch size, the scene's place, the group size, the thread count or the
 * instruction set (the time logit and the update are scalar code, the same for both), so
 * scene b of a batch gives bitwise the chunk it gives alone.
 *
 * Two threads split a group's action rows (and, once per group, its observation rows):
 * each runs a layer's LayerNorm, projection and key / value packing on its rows, waits at a
 * barrier, then attends with its queries and runs the rest of the layer on its rows; one
 * barrier per layer, one after the observation tokens and one at the end of a group. The
 * self-attention keys and values alternate between two buffers, so a layer never
 * overwrites what the other thread still reads. */
#include "kernels.h"

#define MAX_LAYERS 16
#define MAX_HEADS 64
#define W_GLOBAL 12
#define W_PER_LAYER 20
#define GROUP_FLOATS (128 * 1024) /* default group size: the scenes whose workspace fits */

enum { D_EMB, HEADS, D_FF, LAYERS, OBS_DIM, T_OBS, ACT_DIM, T_PRED, STEPS, UPDATE, N_DIMS };
enum { EULER, DDIM };                              /* Flow Matching; Diffusion Policy */
enum { C_SCALE, C_CLIP, C_EPS, N_CONSTS };          /* then 3 LayerNorm eps per layer */
enum { K_S1, K_ST, K_S1C, K_STAU, K_S1TAU, N_COEF }; /* per step (EULER: K_S1 is dt) */

typedef struct {
  const float *ln1_w, *ln1_b, *w_qkv, *b_qkv, *w_so, *b_so, *ln2_w, *ln2_b, *w_cq, *b_cq;
  const float *w_co, *b_co, *ln3_w, *ln3_b, *w1, *b1, *w2, *b2, *w_ckv, *b_ckv;
  float eps1, eps2, eps3;
} Layer;

typedef struct {
  /* sizes: width, heads, head width (padded to 16), MLP width, layers, observation values,
   * observation and action tokens, action values (padded), steps, update */
  int D, H, C, Cp, FF, L, n_in, To, Tp, A, Ap, K, update;
  int Sc, np_s, np_c; /* cross-attention tokens (time + observations); key panel widths */
  int B, G, isa, threads;
  float scale, clip, eps;
  const float *w_act, *b_act, *act_pos, *w_obs1, *b_obs1, *w_obs2, *b_obs2, *cond_pos;
  const float *norm_w, *norm_b, *w_head, *b_head;
  Layer layer[MAX_LAYERS];
  /* inputs */
  const float *obs, *time_kv, *coef;
  float *a; /* (B, T_p, A): the initial noise, replaced by the chunks */
  /* workspace (one group) */
  float *x, *h, *qkv, *o, *y, *f, *out, *ks[2], *vs[2], *oh, *oe, *okv, *kc, *vc;
  float *logits[MAX_THREADS];
  Barrier barrier;
} Sampler;

typedef struct {
  Sampler *S;
  int id;
} Job;

/* Packed attention operands of scene b (of the group) and head h. Self-attention (buffer
 * buf, layer parity): keys as np_s / 16 panels of C x 16 (token i is lane i % 16 of panel
 * i / 16), values as Cp / 16 panels of T_p x 16. Cross-attention of layer l: the same with
 * S_c tokens, token 0 (the time) left zero. */
static float *self_keys(const Sampler *S, int buf, int b, int h) {
  return S->ks[buf] + ((size_t)b * S->H + h) * S->np_s * S->C;
}
static float *self_values(const Sampler *S, int buf, int b, int h) {
  return S->vs[buf] + ((size_t)b * S->H + h) * S->Cp * S->Tp;
}
static float *cross_keys(const Sampler *S, int l, int b, int h) {
  return S->kc + (((size_t)l * S->G + b) * S->H + h) * S->np_c * S->C;
}
static float *cross_values(const Sampler *S, int l, int b, int h) {
  return S->vc + (((size_t)l * S->G + b) * S->H + h) * S->Cp * S->Sc;
}

/* Token i's key (C floats) and value (C floats) of one head into the panels kk (keys) and
 * vv (values of T tokens). */
static void pack_token(float *kk, float *vv, int T, int i, const float *key, const float *value,
                       int C, int Cp) {
  copy_strided(kk + (size_t)(i / NR) * C * NR + i % NR, NR, key, C);
  put_run(vv + (size_t)i * NR, (size_t)T * NR, 0, value, C);
  put_run(vv + (size_t)i * NR, (size_t)T * NR, C, ZEROS, Cp - C);
}

/* x += y for `rows` rows of n (rows of x and y n floats apart). */
static void add_rows(float *restrict x, const float *restrict y, int rows, int n) {
  for (size_t j = 0; j < (size_t)rows * n; j++) x[j] += y[j];
}

/* x[j] *= a for `rows` rows of n floats, `ld` floats apart. */
static void scale_rows(float *x, int ld, float a, int rows, int n) {
  for (int i = 0; i < rows; i++)
    for (int j = 0; j < n; j++) x[(size_t)i * ld + j] *= a;
}

/* sum_e a[e] b[e] as one FMA chain in e order from 0 (a product element's operations). */
static float dot_chain(const float *a, const float *b, int n) {
  float acc = 0.0f;
  for (int e = 0; e < n; e++) {
    acc = fmaf(a[e], b[e], acc);
    KEEP(acc);
  }
  return acc;
}

/* Observation rows [o0, o1) of the group starting at scene g0: their tokens and, per layer,
 * their cross-attention keys and values, packed (token j of a scene is key / value j + 1). */
static void observation_tokens(Sampler *S, int g0, int o0, int o1) {
  const int n = o1 - o0, D = S->D, C = S->C;
  if (n <= 0) return;
  float *oh = S->oh + (size_t)o0 * D, *oe = S->oe + (size_t)o0 * D, *kv = S->okv + (size_t)o0 * 2 * D;
  gemm(S->isa, n, D, S->n_in, S->obs + ((size_t)g0 * S->To + o0) * S->n_in, S->n_in, S->w_obs1,
       S->b_obs1, oh, D);
  mish(S->isa, oh, n * D);
  gemm(S->isa, n, D, D, oh, D, S->w_obs2, S->b_obs2, oe, D);
  for (int r = 0; r < n; r++) add_rows(oe + (size_t)r * D, S->cond_pos + (size_t)((o0 + r) % S->To) * D, 1, D);
  for (int l = 0; l < S->L; l++) {
    gemm(S->isa, n, 2 * D, D, oe, D, S->layer[l].w_ckv, S->layer[l].b_ckv, kv, 2 * D);
    for (int r = o0; r < o1; r++) {
      const int b = r / S->To, j = r % S->To;
      const float *row = kv + (size_t)(r - o0) * 2 * D;
      for (int h = 0; h < S->H; h++)
        pack_token(cross_keys(S, l, b, h), cross_values(S, l, b, h), S->Sc, j + 1, row + h * C,
                   row + D + h * C, C, S->Cp);
    }
  }
}

/* Where head h of row r's attention output goes: o (rows x H Cp); gathered into rows of D
 * by gather_heads where Cp > C. */
static float *head_out(const Sampler *S, int r, int h) { return S->o + ((size_t)r * S->H + h) * S->Cp; }

/* The rows [r0, r1) of o as rows of D (o itself, or h where the heads are padded). */
static const float *gather_heads(Sampler *S, int r0, int r1) {
  if (S->Cp == S->C) return S->o + (size_t)r0 * S->D;
  for (int r = r0; r < r1; r++)
    for (int h = 0; h < S->H; h++)
      memcpy(S->h + (size_t)r * S->D + h * S->C, head_out(S, r, h), sizeof(float) * S->C);
  return S->h + (size_t)r0 * S->D;
}

/* Causal self-attention of the (scaled) queries in qkv's first D columns, rows [r0, r1),
 * over the packed keys and values of buffer buf, into o. */
static void self_attention(Sampler *S, int buf, int id, int r0, int r1) {
  const int Tp = S->Tp, C = S->C, ld = 3 * S->D, ldo = S->H * S->Cp;
  float *lg = S->logits[id];
  for (int b = r0 / Tp; b * Tp < r1; b++) {
    const int i0 = max_int(r0 - b * Tp, 0), i1 = min_int(r1 - b * Tp, Tp), r = b * Tp + i0;
    for (int h = 0; h < S->H; h++) {
      gemm(S->isa, i1 - i0, S->np_s, C, S->qkv + (size_t)r * ld + h * C, ld,
           self_keys(S, buf, b, h), NULL, lg, S->np_s);
      for (int i = i0; i < i1; i++) /* token i attends to tokens 0..i */
        softmax_rows(S->isa, lg + (size_t)(i - i0) * S->np_s, 1, i + 1, S->np_s);
      gemm(S->isa, i1 - i0, C, Tp, lg, S->np_s, self_values(S, buf, b, h), NULL, head_out(S, r, h), ldo);
    }
  }
}

/* Cross-attention of layer l at step k, rows [r0, r1): over the time token (its key and
 * value from time_kv) and the scene's observation tokens, into o. */
static void cross_attention(Sampler *S, int l, int k, int id, int r0, int r1) {
  const int Tp = S->Tp, C = S->C, D = S->D, ld = 3 * D, ldo = S->H * S->Cp, np = S->np_c;
  const float *tkv = S->time_kv + ((size_t)k * S->L + l) * 2 * D;
  float *lg = S->logits[id];
  for (int b = r0 / Tp; b * Tp < r1; b++) {
    const int i0 = max_int(r0 - b * Tp, 0), i1 = min_int(r1 - b * Tp, Tp), r = b * Tp + i0;
    for (int h = 0; h < S->H; h++) {
      const float *q = S->qkv + (size_t)r * ld + h * C, *tk = tkv + h * C, *tv = tkv + D + h * C;
      gemm(S->isa, i1 - i0, np, C, q, ld, cross_keys(S, l, b, h), NULL, lg, np);
      for (int i = 0; i < i1 - i0; i++) lg[(size_t)i * np] = dot_chain(q + (size_t)i * ld, tk, C);
      softmax_rows(S->isa, lg, i1 - i0, S->Sc, np);
      gemm(S->isa, i1 - i0, C, S->Sc, lg, np, cross_values(S, l, b, h), NULL, head_out(S, r, h), ldo);
      for (int i = 0; i < i1 - i0; i++) {
        float *oi = head_out(S, r + i, h);
        const float p = lg[(size_t)i * np];
        for (int e = 0; e < C; e++) oi[e] = fmaf(p, tv[e], oi[e]);
      }
    }
  }
}

/* One pre-norm decoder layer l at step k on rows [r0, r1) (see the file comment). */
static void decoder_layer(Sampler *S, int l, int k, int id, int r0, int r1, int *sense) {
  const Layer *Ly = &S->layer[l];
  const int n = r1 - r0, D = S->D, C = S->C, buf = (k * S->L + l) & 1;
  float *x = S->x + (size_t)r0 * D, *h = S->h + (size_t)r0 * D, *y = S->y + (size_t)r0 * D;
  float *qkv = S->qkv + (size_t)r0 * 3 * D;
  if (n > 0) {
    layer_norm(h, x, Ly->ln1_w, Ly->ln1_b, n, D, Ly->eps1);
    gemm(S->isa, n, 3 * D, D, h, D, Ly->w_qkv, Ly->b_qkv, qkv, 3 * D);
    scale_rows(qkv, 3 * D, S->scale, n, D);
    for (int r = r0; r < r1; r++) {
      const float *row = S->qkv + (size_t)r * 3 * D;
      for (int hd = 0; hd < S->H; hd++)
        pack_token(self_keys(S, buf, r / S->Tp, hd), self_values(S, buf, r / S->Tp, hd), S->Tp,
                   r % S->Tp, row + D + hd * C, row + 2 * D + hd * C, C, S->Cp);
    }
  }
  barrier_wait(&S->barrier, sense);
  if (n <= 0) return;
  self_attention(S, buf, id, r0, r1);
  gemm(S->isa, n, D, D, gather_heads(S, r0, r1), D, Ly->w_so, Ly->b_so, y, D);
  add_rows(x, y, n, D);
  layer_norm(h, x, Ly->ln2_w, Ly->ln2_b, n, D, Ly->eps2);
  gemm(S->isa, n, D, D, h, D, Ly->w_cq, Ly->b_cq, qkv, 3 * D);
  scale_rows(qkv, 3 * D, S->scale, n, D);
  cross_attention(S, l, k, id, r0, r1);
  gemm(S->isa, n, D, D, gather_heads(S, r0, r1), D, Ly->w_co, Ly->b_co, y, D);
  add_rows(x, y, n, D);
  layer_norm(h, x, Ly->ln3_w, Ly->ln3_b, n, D, Ly->eps3);
  float *f = S->f + (size_t)r0 * S->FF;
  gemm(S->isa, n, S->FF, D, h, D, Ly->w1, Ly->b1, f, S->FF);
  gelu(S->isa, f, n * S->FF);
  gemm(S->isa, n, D, S->FF, f, S->FF, Ly->w2, Ly->b2, y, D);
  add_rows(x, y, n, D);
}

/* The update of `rows` rows of a (A values each) by the outputs u (rows of Ap) at step k,
 * each product and sum rounded on its own as torch rounds them (no contraction into FMAs)
 * and in scalar code (the same operations for every element). */
__attribute__((optimize("fp-contract=off", "no-tree-vectorize")))
static void update(const Sampler *S, int k, float *a, const float *u, int rows) {
  const float *c = S->coef + (size_t)k * N_COEF;
  for (int r = 0; r < rows; r++, a += S->A, u += S->Ap)
    for (int j = 0; j < S->A; j++) {
      if (S->update == EULER) {
        const float step = u[j] * c[K_S1];
        a[j] = a[j] + step;
        continue;
      }
      const float noise = c[K_S1] * u[j];
      float a0 = (a[j] - noise) / c[K_ST];
      a0 = a0 < -S->clip ? -S->clip : a0 > S->clip ? S->clip : a0;
      const float scaled = c[K_ST] * a0;
      const float eps = (a[j] - scaled) / c[K_S1C];
      const float clean = c[K_STAU] * a0, rest = c[K_S1TAU] * eps;
      a[j] = clean + rest;
    }
}

/* One thread's share of the K steps of every group. Subnormal results and inputs count as
 * zero meanwhile (MXCSR's FTZ and DAZ, restored at the end), as in the ActionFlow sampler. */
static void *run(void *arg) {
  const Job *job = arg;
  Sampler *S = job->S;
  const int id = job->id, D = S->D, Tp = S->Tp;
  const unsigned int mxcsr = _mm_getcsr();
  _mm_setcsr(mxcsr | 0x8040); /* flush to zero (bit 15), denormals are zero (bit 6) */
  int sense = 0;
  for (int g0 = 0; g0 < S->B; g0 += S->G) { /* the group of scenes [g0, g0 + nb) */
    const int nb = min_int(S->G, S->B - g0);
    int r0, r1, o0, o1; /* this thread's action rows and observation rows */
    split(nb * Tp, S->threads, id, &r0, &r1);
    split(nb * S->To, S->threads, id, &o0, &o1);
    observation_tokens(S, g0, o0, o1);
    barrier_wait(&S->barrier, &sense);
    const int n = r1 - r0;
    float *a = S->a + ((size_t)g0 * Tp + r0) * S->A, *x = S->x + (size_t)r0 * D;
    for (int k = 0; k < S->K; k++) {
      if (n > 0) {
        gemm(S->isa, n, D, S->A, a, S->A, S->w_act, S->b_act, x, D);
        for (int r = r0; r < r1; r++) add_rows(S->x + (size_t)r * D, S->act_pos + (size_t)(r % Tp) * D, 1, D);
      }
      for (int l = 0; l < S->L; l++) decoder_layer(S, l, k, id, r0, r1, &sense);
      if (n > 0) {
        float *h = S->h + (size_t)r0 * D, *u = S->out + (size_t)r0 * S->Ap;
        layer_norm(h, x, S->norm_w, S->norm_b, n, D, S->eps);
        gemm(S->isa, n, S->A, D, h, D, S->w_head, S->b_head, u, S->Ap);
        update(S, k, a, u, n);
      }
    }
    barrier_wait(&S->barrier, &sense); /* the next group's observation tokens overwrite these */
  }
  _mm_setcsr(mxcsr);
  return NULL;
}

/* ------------------------------------------------------------------ API */
static size_t layout(Sampler *S, float *ws) {
  /* sizes derived from dims and S->G; returns the floats needed, assigning pointers when
   * ws != NULL */
  size_t off = 0;
#define TAKE(ptr, count)                                \
  do {                                                  \
    if (ws) (ptr) = ws + off;                           \
    off += (size_t)round_up((int)(count), 16);          \
  } while (0)
  const int R = S->G * S->Tp, Ro = S->G * S->To, GH = S->G * S->H;
  TAKE(S->x, R * S->D);
  TAKE(S->h, R * S->D);
  TAKE(S->qkv, R * 3 * S->D);
  TAKE(S->o, R * S->H * S->Cp);
  TAKE(S->y, R * S->D);
  TAKE(S->f, R * S->FF);
  TAKE(S->out, R * S->Ap);
  for (int b = 0; b < 2; b++) {
    TAKE(S->ks[b], GH * S->np_s * S->C);
    TAKE(S->vs[b], GH * S->Cp * S->Tp);
  }
  TAKE(S->oh, Ro * S->D);
  TAKE(S->oe, Ro * S->D);
  TAKE(S->okv, Ro * 2 * S->D);
  TAKE(S->kc, S->L * GH * S->np_c * S->C);
  TAKE(S->vc, S->L * GH * S->Cp * S->Sc);
  for (int t = 0; t < MAX_THREADS; t++) TAKE(S->logits[t], S->Tp * max_int(S->np_s, S->np_c));
#undef TAKE
  return off;
}

static int setup(Sampler *S, const int *dims, int scenes, int group) {
  S->D = dims[D_EMB], S->H = dims[HEADS], S->FF = dims[D_FF], S->L = dims[LAYERS];
  S->n_in = dims[OBS_DIM], S->To = dims[T_OBS], S->A = dims[ACT_DIM], S->Tp = dims[T_PRED];
  S->K = dims[STEPS], S->update = dims[UPDATE];
  if (S->L < 1 || S->L > MAX_LAYERS || S->H < 1 || S->H > MAX_HEADS || S->D < NR || S->D % NR ||
      S->D % S->H || S->FF < NR || S->FF % NR || S->D > MAX_K || S->FF > MAX_K || S->n_in < 1 ||
      S->n_in > MAX_K || S->To < 1 || S->To >= MAX_K || S->A < 1 || S->A > MAX_K || S->Tp < 1 ||
      S->Tp > MAX_K || S->K < 1 || scenes < 1 || (S->update != EULER && S->update != DDIM))
    return -1;
  S->C = S->D / S->H, S->Cp = round_up(S->C, NR), S->Ap = round_up(S->A, NR);
  S->Sc = S->To + 1, S->np_s = round_up(S->Tp, NR), S->np_c = round_up(S->Sc, NR);
  S->B = scenes;
  if (group < 1) { /* automatic: the scenes whose workspace fits GROUP_FLOATS */
    S->G = 1;
    group = (int)(GROUP_FLOATS / layout(S, NULL));
  }
  S->G = max_int(1, min_int(group, scenes));
  return 0;
}

/* 1 where the AVX-512 kernels can run here (the CPU and the OS support AVX-512F), else 0. */
int kinbi_vec_avx512(void) {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") ? 1 : 0;
}

/* Floats of workspace for these dims and a call with `scenes` scenes in groups of `group`
 * (< 1: automatic): one group's worth; -1: unsupported. */
long kinbi_vec_workspace(const int *dims, int scenes, int group) {
  Sampler S;
  if (setup(&S, dims, scenes, group)) return -1;
  return (long)layout(&S, NULL);
}

/* The chunks of `scenes` scenes, in groups of `group` scenes (< 1: automatic). dims: N_DIMS
 * ints; consts: the attention scale 1 / sqrt(C), DDIM's clip, the final LayerNorm's eps,
 * then each layer's three LayerNorm eps; weights: W_GLOBAL pointers (action_in W packed and
 * b, action_pos (T_p x D), obs_in's W1 packed, b1, W2 packed, b2, cond_pos's observation
 * rows (T_o x D), the final LayerNorm's w and b, the head's W packed and b) and
 * W_PER_LAYER per layer (LN1 w, b; self-attention in_proj W packed, b; out_proj W packed, b;
 * LN2 w, b; cross-attention query W packed, b; out_proj W packed, b; LN3 w, b; linear1 W
 * packed, b; linear2 W packed, b; cross-attention key-value W packed, b). Per scene
 * (scene-major): obs (T_o x OBS_DIM), a (T_p x A): the initial noise, replaced by the chunk;
 * shared: time_kv (K x L x 2D: the time token's keys and values of each step and layer),
 * coef (K x N_COEF). workspace: `floats` floats (kinbi_vec_workspace); isa: AVX2 (0) or
 * AVX512 (1). Returns 0; -1 for unsupported dims, -2 for a too small workspace, -3 for
 * AVX-512 requested where it cannot run. */
int kinbi_vec_sample(const int *dims, const float *consts, const float *const *weights,
                     int scenes, int group, const float *obs, float *a, const float *time_kv,
                     const float *coef, float *workspace, long floats, int threads, int isa) {
  Sampler S;
  if (setup(&S, dims, scenes, group)) return -1;
  if ((long)layout(&S, NULL) > floats) return -2;
  if (isa != AVX2 && (isa != AVX512 || !kinbi_vec_avx512())) return -3;
  S.isa = isa;
  layout(&S, workspace);
  /* never written: the keys' padding lanes, the time token's key lane and value row (the
   * workspace may hold another layout's values) */
  for (int b = 0; b < 2; b++) memset(S.ks[b], 0, sizeof(float) * S.G * S.H * S.np_s * S.C);
  memset(S.kc, 0, sizeof(float) * S.L * S.G * S.H * S.np_c * S.C);
  memset(S.vc, 0, sizeof(float) * S.L * S.G * S.H * S.Cp * S.Sc);
  S.scale = consts[C_SCALE], S.clip = consts[C_CLIP], S.eps = consts[C_EPS];
  const float *const *w = weights;
  S.w_act = w[0], S.b_act = w[1], S.act_pos = w[2], S.w_obs1 = w[3], S.b_obs1 = w[4];
  S.w_obs2 = w[5], S.b_obs2 = w[6], S.cond_pos = w[7], S.norm_w = w[8], S.norm_b = w[9];
  S.w_head = w[10], S.b_head = w[11];
  for (int l = 0; l < S.L; l++) {
    const float *const *v = weights + W_GLOBAL + W_PER_LAYER * l;
    const float *e = consts + N_CONSTS + 3 * l;
    S.layer[l] = (Layer){v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10],
                         v[11], v[12], v[13], v[14], v[15], v[16], v[17], v[18], v[19],
                         e[0], e[1], e[2]};
  }
  S.obs = obs, S.a = a, S.time_kv = time_kv, S.coef = coef;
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
