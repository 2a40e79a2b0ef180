/* kinbi's shared C primitives, included by the samplers (actionflow_sampler.c, vector_sampler.c):
 * matrix products on packed weight panels (AVX2 + FMA register tiles, AVX-512F tiles chosen
 * at run time), the element-wise functions (exp, GELU, Mish), row softmax, LayerNorm, a spin
 * barrier for two threads, and small copies into the panel layouts; the products in
 * kernels_gemm.h, the element-wise and row functions in kernels_rows.h, both included here.
 * All static: each sampler is one translation unit compiled on its own
 * (kinbi/learn/native/build.py).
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

#include "kernels_gemm.h"
#include "kernels_rows.h"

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
