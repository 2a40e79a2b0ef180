/* ActionFlow's flow sampler in one call: all K Euler steps of the chunks of B scenes (float32,
 * x86-64 with AVX2 and FMA; AVX-512F kernels, chosen at run time, where the CPU has them), on
 * one thread or split over two.
 *
 * It computes what kinbi.learn.policies.pose_tokens.FlowStep computes K times, with the same
 * weights (packed by kinbi/learn/native/actionflow.py): tokens s = s_fixed + t_emb[k], the
 * encoder blocks (kinbi.learn.nets.ipa), the linear head and the Euler update of eq. 8.15,
 * p <- p + R u_p dt, R <- R Exp(u_r dt). The blocks' attention is one of three modes
 * (dims[ATTENTION]):
 * - IPA (0): ActionFlow's point IPA (ipa="points", kinbi.learn.nets.ipa.InvariantPointAttention);
 * - MHA (1): noIPA's plain multi-head attention; the action tokens add the pose embedding
 *   MLP(10 p, R) = W2 Mish(W1 [10 p, vec R] + b1) + b2 every step;
 * - FRAME (2): the thesis's IPA (ipa="thesis", kinbi.learn.nets.frame_attention): the MHA
 *   path plus per-token transforms, each head's q, k, v read as C / 4 homogeneous 4-vectors
 *   x = (x3, x_w): q' = (R q3, q_w - p . R q3), k' = (R k3 + k_w p, k_w), v' likewise, and each
 *   head's output o' mapped back into the token's frame, (R^T (o3' - o_w' p), o_w').
 * IPA and FRAME take the first block's input projection as base0 + time0 (its parts fixed
 * over the chunk and per step). Differences from the torch path are
 * float32 rounding only (other summation orders; erf as Abramowitz-Stegun 7.1.26, |error|
 * < 1.5e-7, as ATen's vectorised erf; subnormal values flushed to zero, see run()).
 *
 * Batches. The scenes go through in groups of G scenes (the caller's choice; by default as
 * many as fit GROUP_FLOATS floats of workspace, so that a group's working set stays in L2
 * next to the weights: one scene of the real model's size, where larger groups measured
 * slower, a few of small ones). A group's rows are scene-major, row r = b n_tok + i for
 * token i (action tokens first) of the group's scene b; its action rows also have a compact
 * numbering c = b n_act + i (the last layer, the head and the Euler update only need them).
 * Every linear layer is one matrix product over all the group's rows (or action rows);
 * attention is per scene and head. The group size changes no result.
 *
 * Batch invariance. Every output element of every kernel is computed by the same sequence
 * of float operations whatever its row's position in a register tile, a group or a thread's
 * share, and whatever the batch size: a product element is bias + sum_k A[r][k] B[k][n] as
 * one FMA chain in k order (each tile only decides how many such chains run side by side),
 * element-wise functions act per lane, and each row's reductions (softmax, LayerNorm) have a
 * fixed order. So scene b of a batch gives bitwise the chunk it gives alone, on one thread
 * or two. No code path depends on data or addresses: every loop's trip count is fixed by
 * the sizes (the compiler's alias-check versions of plain copies and single adds give the
 * same values either way). The AVX-512 kernels do the same per-lane operations as the AVX2
 * ones (FMA and division are correctly rounded; the sums' orders are pinned by KEEP), so
 * both give identical results (tests/learn/test_native_batch.py checks all three).
 *
 * The primitives (matrix products on packed panels, exp, GELU, Mish, softmax, LayerNorm, the
 * barrier) are in kernels.h, shared with the Diffusion Policy / Flow Matching sampler
 * (vector_sampler.c); it describes the products' tiles.
 * Attention is two such products per scene and head: logits = [q_aug] . [k_aug]^T with the
 * keys packed as panels, and o = softmax(logits) . [v_aug] with the values packed likewise.
 *
 * Two threads split a group's rows: each computes the input projection, world points and
 * augmented queries / keys / values of its half, waits at a barrier, then attends with its
 * half of the queries and runs the rest of the block on those rows. Per step that is one
 * barrier per block and one after the Euler update; keys, values and queries alternate
 * between two buffers so a block never overwrites what the other thread still reads. */
#include "kernels.h"

#define MAX_LAYERS 16
#define MAX_HEADS 16
#define W_PER_LAYER 12
#define POSE_IN 12 /* noIPA's pose embedding input: scaled position (3), R row-major (9) */
#define GROUP_FLOATS (96 * 1024) /* default group size: the scenes whose workspace fits */

enum { D_EMB, HEADS, HEAD_DIM, QK_POINTS, V_POINTS, D_FF, LAYERS, N_ACT, N_TOK, STEPS, ATTENTION,
       N_DIMS };
enum { IPA, MHA, FRAME };  /* point IPA; noIPA's plain attention; the thesis's frame attention */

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

/* ------------------------------------------------------------------ model */
typedef struct {
  const float *w_in, *b_in, *w_out, *b_out, *ln1_w, *ln1_b, *w1, *b1, *w2, *b2, *ln2_w, *ln2_b;
} Layer;

typedef struct {
  /* sizes */
  int D, H, C, P, V, FF, L, n_act, n_tok, K, attention;
  int F_in, F_out, E, Ev, Ev_pad, n_pad, M;
  int B, G; /* scenes in this call; scenes per group (the workspace holds one group) */
  int isa;
  float a, ln_eps, norm_eps, length_scale;
  float c[MAX_LAYERS][MAX_HEADS];
  Layer layer[MAX_LAYERS];
  const float *w_head, *b_head;
  const float *pose_w1, *pose_b1, *pose_w2, *pose_b2; /* MHA only */
  /* inputs (B scenes) */
  const float *s_fixed, *R_obs, *p_obs, *base0, *time0, *t_emb, *dt;
  float *p_act, *R_act, *chunk;
  /* workspace (one group): token rows r = b n_tok + i, compact action rows c = b n_act + i */
  float *s, *s_act, *frame_R, *frame_p, *proj, *world, *qa[2], *kp[2], *vp[2];
  float *logits[MAX_THREADS], *o, *x, *ao, *h, *y, *out, *pose;
  Barrier barrier;
  int threads;
} Sampler;

typedef struct {
  Sampler *S;
  int id;
} Job;

/* The token row of compact action row c, and the number of action rows before token row r. */
static int action_row(const Sampler *S, int c) { return c / S->n_act * S->n_tok + c % S->n_act; }
static int actions_before(const Sampler *S, int r) {
  return r / S->n_tok * S->n_act + min_int(r % S->n_tok, S->n_act);
}

/* Buffers of scene b (of the group) and head h: augmented queries (n_tok x E, row-major);
 * keys as n_pad / 16 panels of E x 16 (token i is lane i % 16 of panel i / 16); values as
 * Ev_pad / 16 panels of n_tok x 16. */
static float *queries(const Sampler *S, int buf, int b, int h) {
  return S->qa[buf] + ((size_t)b * S->H + h) * S->n_tok * S->E;
}
static float *keys(const Sampler *S, int buf, int b, int h) {
  return S->kp[buf] + ((size_t)b * S->H + h) * S->n_pad * S->E;
}
static float *values(const Sampler *S, int buf, int b, int h) {
  return S->vp[buf] + ((size_t)b * S->H + h) * S->Ev_pad * S->n_tok;
}

/* World points w (3 x M, coordinate-major) = R x + p of the local points pts (3 x M). */
static inline void to_world(float *restrict w, const float *restrict pts, const float *restrict R,
                            const float *restrict p, int M) {
  for (int x = 0; x < 3; x++)
    for (int m = 0; m < M; m++)
      w[x * M + m] = R[3 * x] * pts[m] + R[3 * x + 1] * pts[M + m] + R[3 * x + 2] * pts[2 * M + m] + p[x];
}

/* Token rows [r0, r1): projection to world points and augmented q / k / v of layer l (its
 * proj rows already computed) into buffer `buf`, written in place (no staging rows: reading
 * back a row just written as scalars stalls store forwarding). Inlined twice: for the
 * default sizes as constants (every loop unrolled) and for any sizes. */
static inline __attribute__((always_inline)) void prepare_ipa_rows(
    Sampler *S, int l, int buf, int r0, int r1, const int H, const int C, const int P,
    const int V) {
  const int M = H * (2 * P + V), E = C + 3 * P + 1, HC = H * C, HP = H * P, T = S->n_tok;
  const int Ev = C + 3 * V, Ev_pad = round_up(Ev, NR);
  const size_t vpanel = (size_t)T * NR; /* floats from one value panel to the next */
  for (int r = r0; r < r1; r++) {
    const int b = r / T, i = r % T, lane = i % NR, panel = i / NR;
    const float *pr = S->proj + (size_t)r * S->F_in;
    float *w = S->world + (size_t)r * 3 * M;
    to_world(w, pr + 3 * HC, S->frame_R + 9 * r, S->frame_p + 3 * r, M);
    for (int h = 0; h < H; h++) {
      const float ch = S->c[l][h], ch2 = 2.0f * ch;
      /* q_aug = [a q, 2 c_h q_pts, -c_h] */
      float *q = queries(S, buf, b, h) + (size_t)i * E;
      copy_scaled(q, pr + h * C, S->a, C);
      for (int x = 0; x < 3; x++) copy_scaled(q + C + x * P, w + x * M + h * P, ch2, P);
      q[C + 3 * P] = -ch;
      /* k_aug = [k, k_pts, |k_pts|^2]: lane i of panel i / 16, one value per row e */
      float *kk = keys(S, buf, b, h) + (size_t)panel * E * NR + lane, k2 = 0.0f;
      copy_strided(kk, NR, pr + HC + h * C, C);
      for (int x = 0; x < 3; x++) {
        const float *kw = w + x * M + HP + h * P;
        copy_strided(kk + (C + x * P) * NR, NR, kw, P);
        for (int j = 0; j < P; j++) k2 += kw[j] * kw[j];
      }
      kk[(C + 3 * P) * NR] = k2;
      /* v_aug = [v, v_pts, 0...]: entry e in lane e % 16 of row i of value panel e / 16 */
      float *vv = values(S, buf, b, h) + (size_t)i * NR;
      put_run(vv, vpanel, 0, pr + 2 * HC + h * C, C);
      for (int x = 0; x < 3; x++) put_run(vv, vpanel, C + x * V, w + x * M + 2 * HP + h * V, V);
      put_run(vv, vpanel, Ev, ZEROS, Ev_pad - Ev);
    }
  }
}

static void prepare_attention(Sampler *S, int l, int buf, int r0, int r1) {
  if (S->H == 4 && S->C == 16 && S->P == 4 && S->V == 8)
    prepare_ipa_rows(S, l, buf, r0, r1, 4, 16, 4, 8);
  else
    prepare_ipa_rows(S, l, buf, r0, r1, S->H, S->C, S->P, S->V);
}

/* FRAME's transforms of one homogeneous 4-vector x = (x3, x_w) by a token's frame (R
 * row-major, p), as kinbi.learn.nets.frame_attention.FrameAttention does: a query
 * (T^-1)^T x = (R x3, x_w - p . R x3) times a; a key or value T x = (R x3 + x_w p, x_w);
 * and an attention output back into the frame, T^-1 o = (R^T (o3 - o_w p), o_w). d[e stride]
 * is entry e of the result. */
static inline void frame_query(float *restrict d, int stride, const float *restrict x,
                               const float *restrict R, const float *restrict p, float a) {
  const float y0 = R[0] * x[0] + R[1] * x[1] + R[2] * x[2];
  const float y1 = R[3] * x[0] + R[4] * x[1] + R[5] * x[2];
  const float y2 = R[6] * x[0] + R[7] * x[1] + R[8] * x[2];
  d[0] = a * y0, d[stride] = a * y1, d[2 * stride] = a * y2;
  d[3 * stride] = a * (x[3] - (p[0] * y0 + p[1] * y1 + p[2] * y2));
}
static inline void frame_point(float *restrict d, int stride, const float *restrict x,
                               const float *restrict R, const float *restrict p) {
  d[0] = R[0] * x[0] + R[1] * x[1] + R[2] * x[2] + x[3] * p[0];
  d[stride] = R[3] * x[0] + R[4] * x[1] + R[5] * x[2] + x[3] * p[1];
  d[2 * stride] = R[6] * x[0] + R[7] * x[1] + R[8] * x[2] + x[3] * p[2];
  d[3 * stride] = x[3];
}
static inline void frame_local(float *restrict d, const float *restrict o,
                               const float *restrict R, const float *restrict p) {
  const float d0 = o[0] - o[3] * p[0], d1 = o[1] - o[3] * p[1], d2 = o[2] - o[3] * p[2];
  d[0] = R[0] * d0 + R[3] * d1 + R[6] * d2;
  d[1] = R[1] * d0 + R[4] * d1 + R[7] * d2;
  d[2] = R[2] * d0 + R[5] * d1 + R[8] * d2;
  d[3] = o[3];
}

/* Token rows [r0, r1): multi-head q (scaled by a = 1/sqrt(C)), k, v into `buf` (inlined as
 * prepare_ipa_rows): as projected (MHA), or with `frame` (FRAME) each 4-vector transformed
 * by the token's frame (frame_query, frame_point), written straight into the layouts. */
static inline __attribute__((always_inline)) void prepare_mha_rows(
    Sampler *S, int buf, int r0, int r1, const int H, const int C, const int frame) {
  const int HC = H * C, T = S->n_tok;
  const size_t vpanel = (size_t)T * NR;
  const float a = S->a;
  for (int r = r0; r < r1; r++) {
    const int b = r / T, i = r % T, lane = i % NR, panel = i / NR;
    const float *pr = S->proj + (size_t)r * S->F_in;
    const float *R = S->frame_R + 9 * r, *p = S->frame_p + 3 * r;
    for (int h = 0; h < H; h++) {
      float *q = queries(S, buf, b, h) + (size_t)i * C;
      float *kk = keys(S, buf, b, h) + (size_t)panel * C * NR + lane;
      float *vv = values(S, buf, b, h) + (size_t)i * NR;
      const float *qs = pr + h * C, *ks = pr + HC + h * C, *vs = pr + 2 * HC + h * C;
      if (frame) {
        for (int j = 0; j < C; j += 4) { /* a 4-vector stays in one value panel (16 % 4 = 0) */
          frame_query(q + j, 1, qs + j, R, p, a);
          frame_point(kk + (size_t)j * NR, NR, ks + j, R, p);
          frame_point(vv + (size_t)(j / NR) * vpanel + j % NR, 1, vs + j, R, p);
        }
      } else {
        copy_scaled(q, qs, a, C);
        copy_strided(kk, NR, ks, C);
        put_run(vv, vpanel, 0, vs, C);
      }
      put_run(vv, vpanel, C, ZEROS, round_up(C, NR) - C);
    }
  }
}

static void prepare_mha(Sampler *S, int buf, int r0, int r1) {
  const int frame = S->attention == FRAME;
  if (S->H == 4 && S->C == 16) {
    if (frame) prepare_mha_rows(S, buf, r0, r1, 4, 16, 1);
    else prepare_mha_rows(S, buf, r0, r1, 4, 16, 0);
  } else if (frame) {
    prepare_mha_rows(S, buf, r0, r1, S->H, S->C, 1);
  } else {
    prepare_mha_rows(S, buf, r0, r1, S->H, S->C, 0);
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

/* Rows [r0, r1) as queries: token rows, or with `act` compact action rows (the last layer,
 * whose other rows nobody reads; their residual stream is gathered into s_act). Attention
 * per scene and head, output points back in each token's frame, to_out, residual +
 * LayerNorm, MLP, residual + LayerNorm (the residual rows updated in place). */
static void attend_and_update(Sampler *S, int l, int buf, int id, int act, int r0, int r1) {
  const int H = S->H, C = S->C, V = S->V, HC = H * C, HV = H * V, n = r1 - r0, D = S->D;
  const int Ev_pad = S->Ev_pad, n_pad = S->n_pad, T = S->n_tok, per_scene = act ? S->n_act : T;
  const Layer *Ly = &S->layer[l];
  if (n <= 0) return;
  float *s = act ? S->s_act : S->s, *lg = S->logits[id];
  if (act)
    for (int c = r0; c < r1; c++)
      memcpy(s + (size_t)c * D, S->s + (size_t)action_row(S, c) * D, sizeof(float) * D);
  for (int b = r0 / per_scene; b * per_scene < r1; b++) { /* the scenes' query runs */
    const int i0 = max_int(r0 - b * per_scene, 0), i1 = min_int(r1 - b * per_scene, per_scene);
    for (int h = 0; h < H; h++) {
      gemm(S->isa, i1 - i0, n_pad, S->E, queries(S, buf, b, h) + (size_t)i0 * S->E, S->E,
           keys(S, buf, b, h), NULL, lg, n_pad);
      softmax_rows(S->isa, lg, i1 - i0, T, n_pad);
      gemm(S->isa, i1 - i0, Ev_pad, T, lg, n_pad, values(S, buf, b, h), NULL,
           S->o + ((size_t)(b * per_scene + i0) * H + h) * Ev_pad, H * Ev_pad);
    }
  }
  for (int c = r0; c < r1; c++) {
    const int r = act ? action_row(S, c) : c;
    const float *o = S->o + (size_t)c * H * Ev_pad, *R = S->frame_R + 9 * r, *p = S->frame_p + 3 * r;
    float *X = S->x + (size_t)c * S->F_out;
    if (S->attention == FRAME) { /* each 4-vector back into the token's frame */
      for (int h = 0; h < H; h++)
        for (int j = 0; j < C; j += 4) frame_local(X + h * C + j, o + h * Ev_pad + j, R, p);
      continue;
    }
    for (int h = 0; h < H; h++)
      for (int j = 0; j < C; j++) X[h * C + j] = o[h * Ev_pad + j];
    if (S->attention == MHA) continue;
    float *loc = X + HC, *norm = X + HC + 3 * HV;
    for (int h = 0; h < H; h++) {
      float *l0 = loc + h * V;
      to_local(o + h * Ev_pad + C, V, R, p, S->norm_eps, l0, l0 + HV, l0 + 2 * HV, norm + h * V);
    }
  }
  const int FF = S->FF;
  float *sr = s + (size_t)r0 * D;
  gemm(S->isa, n, D, S->F_out, S->x + (size_t)r0 * S->F_out, S->F_out, Ly->w_out, Ly->b_out,
       S->ao + (size_t)r0 * D, D);
  for (int i = 0; i < n; i++)
    add_layer_norm(sr + (size_t)i * D, S->ao + (size_t)(r0 + i) * D, Ly->ln1_w, Ly->ln1_b, D, S->ln_eps);
  float *hb = S->h + (size_t)r0 * FF;
  gemm(S->isa, n, FF, D, sr, D, Ly->w1, Ly->b1, hb, FF);
  gelu(S->isa, hb, n * FF);
  gemm(S->isa, n, D, FF, hb, FF, Ly->w2, Ly->b2, S->y + (size_t)r0 * D, D);
  for (int i = 0; i < n; i++)
    add_layer_norm(sr + (size_t)i * D, S->y + (size_t)(r0 + i) * D, Ly->ln2_w, Ly->ln2_b, D, S->ln_eps);
}


/* One thread's share of the K steps of every group. Subnormal results and inputs count as
 * zero meanwhile (MXCSR's FTZ and DAZ, restored at the end): far below float32 rounding
 * here (tiny softmax weights, erf's tail), but each costs a microcode assist (measured: up
 * to twice the time of a chunk, depending on the scene). */
static void *run(void *arg) {
  const Job *job = arg;
  Sampler *S = job->S;
  const int id = job->id, D = S->D, F_in = S->F_in, T = S->n_tok, A = S->n_act, n_obs = T - A;
  const unsigned int mxcsr = _mm_getcsr();
  _mm_setcsr(mxcsr | 0x8040); /* flush to zero (bit 15), denormals are zero (bit 6) */
  int sense = 0;
  for (int g0 = 0; g0 < S->B; g0 += S->G) { /* the group of scenes [g0, g0 + nb) */
    const int nb = min_int(S->G, S->B - g0);
    int t0, t1, a0, a1; /* this thread's token rows and compact action rows */
    split(nb * T, S->threads, id, &t0, &t1);
    split(nb * A, S->threads, id, &a0, &a1);
    const float *s_fixed = S->s_fixed + (size_t)g0 * T * D;
    const float *base0 = S->attention != MHA ? S->base0 + (size_t)g0 * T * F_in : NULL;
    float *p_act = S->p_act + (size_t)g0 * A * 3, *R_act = S->R_act + (size_t)g0 * A * 9;
    float *chunk = S->chunk + (size_t)g0 * A * 8;
    for (int r = t0; r < t1; r++) { /* frames: the action poses, the observation frames */
      const int b = r / T, i = r % T;
      if (i < A) {
        memcpy(S->frame_R + 9 * r, R_act + 9 * (b * A + i), 9 * sizeof(float));
        for (int x = 0; x < 3; x++) S->frame_p[3 * r + x] = S->length_scale * p_act[3 * (b * A + i) + x];
      } else {
        const size_t o = (size_t)(g0 + b) * n_obs + i - A;
        memcpy(S->frame_R + 9 * r, S->R_obs + 9 * o, 9 * sizeof(float));
        memcpy(S->frame_p + 3 * r, S->p_obs + 3 * o, 3 * sizeof(float));
      }
    }
    for (int k = 0; k < S->K; k++) {
      for (int r = t0; r < t1; r++) {
        for (int j = 0; j < D; j++) S->s[(size_t)r * D + j] = s_fixed[(size_t)r * D + j] + S->t_emb[(size_t)k * D + j];
        if (S->attention != MHA) /* the first projection: its fixed part plus its time part */
          for (int j = 0; j < F_in; j++)
            S->proj[(size_t)r * F_in + j] = base0[(size_t)r * F_in + j] + S->time0[(size_t)k * F_in + j];
      }
      /* noIPA: s += MLP(10 p, R) for the action tokens among this thread's rows, which are
       * the compact action rows [c0, c1) */
      const int c0 = actions_before(S, t0), c1 = actions_before(S, t1);
      if (S->attention == MHA && c1 > c0) {
        for (int c = c0; c < c1; c++) {
          float *row = S->pose + (size_t)c * POSE_IN;
          const int r = action_row(S, c);
          memcpy(row, S->frame_p + 3 * r, 3 * sizeof(float));
          memcpy(row + 3, S->frame_R + 9 * r, 9 * sizeof(float));
        }
        float *hid = S->h + (size_t)c0 * D;
        gemm(S->isa, c1 - c0, D, POSE_IN, S->pose + (size_t)c0 * POSE_IN, POSE_IN, S->pose_w1,
             S->pose_b1, hid, D);
        mish(S->isa, hid, (c1 - c0) * D);
        gemm(S->isa, c1 - c0, D, D, hid, D, S->pose_w2, S->pose_b2, S->y + (size_t)c0 * D, D);
        for (int c = c0; c < c1; c++) {
          float *sr = S->s + (size_t)action_row(S, c) * D;
          for (int j = 0; j < D; j++) sr[j] += S->y[(size_t)c * D + j];
        }
      }
      for (int l = 0; l < S->L; l++) {
        const int buf = (k * S->L + l) & 1, last = l == S->L - 1;
        if (l > 0 || S->attention == MHA)
          gemm(S->isa, t1 - t0, F_in, D, S->s + (size_t)t0 * D, D, S->layer[l].w_in,
               S->layer[l].b_in, S->proj + (size_t)t0 * F_in, F_in);
        if (S->attention == IPA) prepare_attention(S, l, buf, t0, t1);
        else prepare_mha(S, buf, t0, t1); /* MHA, or FRAME: MHA with the frames' transforms */
        barrier_wait(&S->barrier, &sense);
        if (last) attend_and_update(S, l, buf, id, 1, a0, a1);
        else attend_and_update(S, l, buf, id, 0, t0, t1);
      }
      /* head and Euler update of this thread's action rows */
      gemm(S->isa, a1 - a0, NR, D, S->s_act + (size_t)a0 * D, D, S->w_head, S->b_head,
           S->out + (size_t)a0 * NR, NR);
      const float dt = S->dt[k];
      for (int c = a0; c < a1; c++) {
        const float *u = S->out + (size_t)c * NR;
        const int r = action_row(S, c);
        float *R = R_act + 9 * c, *p = p_act + 3 * c, E[9], Rn[9];
        const float w[3] = {u[3] * dt, u[4] * dt, u[5] * dt};
        for (int x = 0; x < 3; x++) p[x] += (R[3 * x] * u[0] + R[3 * x + 1] * u[1] + R[3 * x + 2] * u[2]) * dt;
        so3_exp(w, E);
        for (int x = 0; x < 3; x++)
          for (int y = 0; y < 3; y++)
            Rn[3 * x + y] = R[3 * x] * E[y] + R[3 * x + 1] * E[3 + y] + R[3 * x + 2] * E[6 + y];
        memcpy(R, Rn, sizeof Rn);
        memcpy(S->frame_R + 9 * r, Rn, sizeof Rn);
        for (int x = 0; x < 3; x++) S->frame_p[3 * r + x] = S->length_scale * p[x];
        if (k == S->K - 1) { /* the chunk row: p, wxyz (w >= 0), gripper clipped to [-1, 1] */
          float *row = chunk + 8 * c;
          memcpy(row, p, 3 * sizeof(float));
          matrix_to_quat(Rn, row + 3);
          row[7] = u[6] < -1.0f ? -1.0f : u[6] > 1.0f ? 1.0f : u[6];
        }
      }
      barrier_wait(&S->barrier, &sense);
    }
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
  const int T = S->G * S->n_tok, A = S->G * S->n_act;
  TAKE(S->s, T * S->D);
  TAKE(S->s_act, A * S->D);
  TAKE(S->frame_R, T * 9);
  TAKE(S->frame_p, T * 3);
  TAKE(S->proj, T * S->F_in);
  TAKE(S->world, T * 3 * S->M);
  for (int b = 0; b < 2; b++) {
    TAKE(S->qa[b], S->H * T * S->E);
    TAKE(S->kp[b], S->H * S->G * S->n_pad * S->E);
    TAKE(S->vp[b], S->H * S->Ev_pad * T);
  }
  for (int t = 0; t < MAX_THREADS; t++) TAKE(S->logits[t], S->n_tok * S->n_pad);
  TAKE(S->o, T * S->H * S->Ev_pad);
  TAKE(S->x, T * S->F_out);
  TAKE(S->ao, T * S->D);
  TAKE(S->h, T * S->FF);
  TAKE(S->y, T * S->D);
  TAKE(S->out, A * NR);
  TAKE(S->pose, A * POSE_IN);
#undef TAKE
  return off;
}

static int setup(Sampler *S, const int *dims, int scenes, int group) {
  S->D = dims[D_EMB], S->H = dims[HEADS], S->C = dims[HEAD_DIM], S->P = dims[QK_POINTS];
  S->V = dims[V_POINTS], S->FF = dims[D_FF], S->L = dims[LAYERS], S->n_act = dims[N_ACT];
  S->n_tok = dims[N_TOK], S->K = dims[STEPS], S->attention = dims[ATTENTION];
  if (S->L < 1 || S->L > MAX_LAYERS || S->H < 1 || S->H > MAX_HEADS || S->D % NR || S->FF % NR ||
      S->D != S->H * S->C || S->n_act < 1 || S->n_act > S->n_tok || S->K < 1 || scenes < 1)
    return -1;
  if (S->attention != IPA && S->attention != MHA && S->attention != FRAME) return -1;
  if (S->attention == FRAME && S->C % 4) return -1; /* whole homogeneous 4-vectors per head */
  if (S->attention != IPA) S->P = S->V = 0; /* no points: q, k, v and the output are C wide */
  S->M = S->H * (2 * S->P + S->V);
  S->F_in = 3 * S->H * S->C + 3 * S->M;
  S->F_out = S->H * (S->C + 4 * S->V);
  S->E = S->attention == IPA ? S->C + 3 * S->P + 1 : S->C;
  S->Ev = S->C + 3 * S->V;
  S->Ev_pad = round_up(S->Ev, NR);
  S->n_pad = round_up(S->n_tok, NR);
  if (S->F_in % NR || S->D > MAX_K || S->FF > MAX_K || S->F_out > MAX_K || S->E > MAX_K ||
      S->Ev_pad > MAX_K || S->n_tok > MAX_K)
    return -1;
  S->B = scenes;
  if (group < 1) { /* automatic: the scenes whose workspace fits GROUP_FLOATS */
    S->G = 1;
    group = (int)(GROUP_FLOATS / layout(S, NULL));
  }
  S->G = max_int(1, min_int(group, scenes));
  return 0;
}

/* 1 where the AVX-512 kernels can run here (the CPU and the OS support AVX-512F), else 0. */
int kinbi_af_avx512(void) {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512f") ? 1 : 0;
}

/* Floats of workspace for these dims and a call with `scenes` scenes in groups of `group`
 * (< 1: automatic): one group's worth; -1: unsupported. */
long kinbi_af_workspace(const int *dims, int scenes, int group) {
  Sampler S;
  if (setup(&S, dims, scenes, group)) return -1;
  return (long)layout(&S, NULL);
}

/* The chunks of `scenes` scenes, in groups of `group` scenes (< 1: automatic). dims: N_DIMS
 * ints (ATTENTION: IPA, MHA or FRAME); consts: a, ln_eps, norm_eps, length_scale, then c
 * (L x H; IPA's point weights, unused by MHA and FRAME); weights: W_PER_LAYER pointers per
 * layer, the head's two, and for MHA the pose embedding's four (W1 packed, b1, W2 packed,
 * b2). Per scene (scene-major, contiguous): s_fixed (n_tok x D), R_obs (n_obs x 9), p_obs
 * (n_obs x 3), base0 (n_tok x F_in, IPA and FRAME, else NULL); shared by all scenes: time0
 * (K x F_in, IPA and FRAME),
 * t_emb (K x D), dt (K); per scene p_act (n_act x 3), R_act (n_act x 9): the initial action
 * poses, replaced by the final ones; chunk (n_act x 8): the final poses as position, wxyz
 * quaternion and the last gripper prediction clipped to [-1, 1]. workspace: `floats` floats
 * (kinbi_af_workspace); isa: AVX2 (0) or AVX512 (1). Returns 0; -1 for unsupported dims, -2
 * for a too small workspace, -3 for AVX-512 requested where it cannot run. */
int kinbi_af_sample(const int *dims, const float *consts, const float *const *weights,
                    int scenes, int group, const float *s_fixed, const float *R_obs, const float *p_obs,
                    const float *base0, const float *time0, const float *t_emb, const float *dt,
                    float *p_act, float *R_act, float *chunk, float *workspace, long floats,
                    int threads, int isa) {
  Sampler S;
  if (setup(&S, dims, scenes, group)) return -1;
  if ((long)layout(&S, NULL) > floats) return -2;
  if (isa != AVX2 && (isa != AVX512 || !kinbi_af_avx512())) return -3;
  S.isa = isa;
  layout(&S, workspace);
  /* the keys' padding lanes (tokens n_tok .. n_pad - 1) are never written: zero them, as the
   * workspace may hold another layout's values (their logits are discarded anyway) */
  for (int b = 0; b < 2; b++) memset(S.kp[b], 0, sizeof(float) * S.H * S.G * S.n_pad * S.E);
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
