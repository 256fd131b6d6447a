/* roscom_opt's linear-algebra kernels: allocation-free loops that replace the generated bodies of
 * the maps' kernel Functions (roscom_opt/kernels.py). Each computes what its CasADi definition in
 * roscom_opt/compact.py computes, up to round-off: the same operations, in the same order except
 * where a kernel's comment says it reassociates a sum. The interpreted path runs those definitions. Every kernel is written once per size (RK_M, RK_N, RK_K, RK_NZ, RK_IT are
 * replaced by the system's constants, RK_SIZES by them joined), so that the loops have constant
 * trip counts that the compiler unrolls and vectorises; scratch is on the stack, nothing is
 * allocated. A NULL input is all zeros and a NULL output is not wanted, as in CasADi's calling
 * convention. Matrices are column-major. */
/* @common */
#define RK_PIVOT_FLOOR 1e-24 /* roscom_opt.tangent._PIVOT_FLOOR */
#if defined(__GNUC__) && !defined(__clang__)
#define RK_UNROLL _Pragma("GCC unroll 16")
#else
#define RK_UNROLL
#endif
/* A helper called with constant sizes, inlined so that they stay constants in its loops. */
#if defined(__GNUC__)
#define RK_INLINE static inline __attribute__((always_inline))
#else
#define RK_INLINE static inline
#endif

/* Each kernel also built for AVX2 and chosen at load time where the CPU has it (glibc's ifunc): the
 * same operations in the same order on wider registers, so the same bits; no FMA, which would round
 * differently from the interpreted path. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__GLIBC__)
#define RK_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define RK_CLONES
#endif

/* x, or the zeros that a NULL x stands for (written into the n values of zeros). */
static const casadi_real* rk_input(const casadi_real* x, casadi_real* zeros, long n) {
  long i;
  if (x) return x;
  for (i = 0; i < n; ++i) zeros[i] = 0.0;
  return zeros;
}

/* c = a b, a (rows x inner) and b (inner x cols), all column-major, in tiles of 4 x 4 held in
 * registers. Each entry is summed over the inner index in order from 0, as one column at a time
 * would sum it, so the tiles change the speed and not the bits; a Gram matrix R^T R comes out
 * symmetric to the bit, since r_i r_j and r_j r_i are the same product. With lower set (a square
 * product known to be symmetric), only the tiles and entries on and below the diagonal are formed. */
RK_INLINE void rk_product(const casadi_real* a, const casadi_real* b, casadi_real* c, long rows, long inner, long cols,
                          int lower) {
  enum { t = 4 };
  long i, j, l, rt = rows - rows % t, ct = cols - cols % t;
  int ii, jj;
  if (rows < 2 * t || cols < 2 * t) { /* too small for tiles: their edges would be most of it */
    for (j = 0; j < cols; ++j) {
      casadi_real* cj = c + j * rows;
      long first = lower ? j : 0;
      RK_UNROLL
      for (i = first; i < rows; ++i) cj[i] = 0.0;
      RK_UNROLL
      for (l = 0; l < inner; ++l) {
        const casadi_real* al = a + l * rows;
        casadi_real blj = b[j * inner + l];
        RK_UNROLL
        for (i = first; i < rows; ++i) cj[i] += al[i] * blj;
      }
    }
    return;
  }
  for (j = 0; j < ct; j += t) {
    for (i = lower ? j : 0; i < rt; i += t) {
      casadi_real acc[t][t];
      RK_UNROLL
      for (jj = 0; jj < t; ++jj) {
        RK_UNROLL
        for (ii = 0; ii < t; ++ii) acc[jj][ii] = 0.0;
      }
      for (l = 0; l < inner; ++l) {
        const casadi_real* al = a + l * rows + i;
        RK_UNROLL
        for (jj = 0; jj < t; ++jj) {
          casadi_real blj = b[(j + jj) * inner + l];
          RK_UNROLL
          for (ii = 0; ii < t; ++ii) acc[jj][ii] += al[ii] * blj;
        }
      }
      RK_UNROLL
      for (jj = 0; jj < t; ++jj) {
        RK_UNROLL
        for (ii = 0; ii < t; ++ii) c[(j + jj) * rows + i + ii] = acc[jj][ii];
      }
    }
  }
  /* the edges: the rows below the last tile in the tiled columns, then the columns after them */
  for (j = 0; j < cols; ++j)
    for (i = j < ct ? rt : (lower ? j : 0); i < rows; ++i) {
      casadi_real acc = 0.0;
      RK_UNROLL
      for (l = 0; l < inner; ++l) acc += a[l * rows + i] * b[j * inner + l];
      c[j * rows + i] = acc;
    }
}

/* at = a^T, a (rows x cols), both column-major. */
RK_INLINE void rk_transpose(const casadi_real* a, casadi_real* at, long rows, long cols) {
  long i, j;
  for (i = 0; i < rows; ++i) {
    RK_UNROLL
    for (j = 0; j < cols; ++j) at[i * cols + j] = a[j * rows + i];
  }
}

/* g = Y^T Y for Y (nz x k). With fewer than the product's tiles' 8 columns, each entry is a dot of
 * two columns of Y in 16 partial sums (vectors the compiler keeps in registers): through the
 * product's untiled path such a Gram matrix (a 7-joint basis, nz ~ 100) ran at a third of the
 * speed, each entry one chain of nz dependent additions. Otherwise through Y^T held column by
 * column in xt (nz k values of scratch) and the tiled product. */
RK_INLINE void rk_gram(const casadi_real* y, casadi_real* xt, casadi_real* g, long nz, long k) {
  enum { lanes = 16 };
  long i, j, l;
  if (k < 8) {
    long lt = nz - nz % lanes;
    int q, r;
    for (j = 0; j < k; ++j)
      for (i = j; i < k; ++i) {
        const casadi_real *a = y + i * nz, *b = y + j * nz;
        casadi_real part[lanes], sum;
        RK_UNROLL
        for (q = 0; q < lanes; ++q) part[q] = 0.0;
        for (l = 0; l < lt; l += lanes) {
          RK_UNROLL
          for (q = 0; q < lanes; ++q) part[q] += a[l + q] * b[l + q];
        }
        for (q = 1; q < lanes; q *= 2) /* pairwise, lanes a power of two */
          for (r = 0; r < lanes; r += 2 * q) part[r] += part[r + q];
        sum = part[0];
        for (; l < nz; ++l) sum += a[l] * b[l];
        g[j * k + i] = g[i * k + j] = sum;
      }
    return;
  }
  rk_transpose(y, xt, nz, k);
  rk_product(xt, y, g, k, nz, k, 1);
  for (j = 1; j < k; ++j)
    for (i = 0; i < j; ++i) g[j * k + i] = g[i * k + j];
}

/* max |g - I| for g (k x k). */
RK_INLINE casadi_real rk_defect(const casadi_real* g, long k) {
  casadi_real defect = 0.0;
  long i, j;
  for (j = 0; j < k; ++j)
    for (i = 0; i < k; ++i) defect = fmax(defect, fabs(g[j * k + i] - (i == j)));
  return defect;
}

/* @lowrank_factor
 * (U^T, d, damping) -> (F, smallest pivot): the factor of A = U U^T + diag(d) + damping I (U is
 * m x n) in the order of its rows. The Cholesky factor of A is L[i][j] = u_i . w_j (i > j) with
 * pivots p_j, where M_0 = I, v_j = M_j u_j, p_j^2 = d_j + damping + u_j . v_j, w_j = v_j / p_j and
 * M_{j+1} = M_j - w_j w_j^T: m n^2 multiply-adds instead of m^3 / 6. A pivot at or below the floor
 * drops its column (w_j = 0), as the semi-definite Cholesky does. F holds [w_j; 1 / p_j] in column j
 * (the definition holds p_j: F is only passed from this kernel to the solves, which multiply). */
RK_CLONES static int rk_lowrank_factor_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { m = RK_M, n = RK_N };
  casadi_real z0[n * m], z1[m], M[n * n], f0[(n + 1) * m], smallest = 0.0;
  const casadi_real* ut = rk_input(arg[0], z0, n * m);
  const casadi_real* d = rk_input(arg[1], z1, m);
  casadi_real damping = arg[2] ? arg[2][0] : 0.0;
  casadi_real* f = res[0] ? res[0] : f0;
  int i, a, j;
  for (i = 0; i < n * n; ++i) M[i] = 0.0;
  for (i = 0; i < n; ++i) M[i * n + i] = 1.0;
  for (j = 0; j < m; ++j) {
    const casadi_real* u = ut + (long)j * n;
    casadi_real w[n], uv = 0.0, pivot2, p;
    RK_UNROLL
    for (i = 0; i < n; ++i) w[i] = 0.0;
    RK_UNROLL
    for (a = 0; a < n; ++a) {
      RK_UNROLL
      for (i = 0; i < n; ++i) w[i] += M[a * n + i] * u[a];
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) uv += u[i] * w[i];
    pivot2 = d[j] + damping + uv;
    p = sqrt(fmax(pivot2, RK_PIVOT_FLOOR));
    if (pivot2 > RK_PIVOT_FLOOR) {
      RK_UNROLL
      for (i = 0; i < n; ++i) w[i] /= p;
      RK_UNROLL
      for (a = 0; a < n; ++a) {
        RK_UNROLL
        for (i = 0; i < n; ++i) M[a * n + i] -= w[i] * w[a];
      }
    } else {
      RK_UNROLL
      for (i = 0; i < n; ++i) w[i] = 0.0;
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) f[(long)j * (n + 1) + i] = w[i];
    f[(long)j * (n + 1) + n] = 1.0 / p;
    smallest = j ? fmin(smallest, p) : p;
  }
  if (res[1]) res[1][0] = smallest;
  return 0;
}

/* @lowrank_solve
 * (U^T, F, B) -> (X, U^T X) with A X = B, F from the factor: forward substitution
 * y_j = (b_j - u_j . t) / p_j, t += w_j y_j; back substitution x_j = (y_j - w_j . r) / p_j,
 * r += u_j x_j, whose final r is U^T X: 4 m n k multiply-adds. With RK_PROJECT, the inputs are
 * (U^T, F, N_q, E N_s) and B = U N_q + E N_s (the projection's J N_prev). t and r are held n x k
 * row by row (k contiguous), so the columns of B are swept together.
 * Each row looks one row ahead: u_j . t is taken before t holds the previous row's w_{j-1} y_{j-1},
 * and that row's share is added as l_j y_{j-1}, with l_j = u_j . w_{j-1} = L[j][j-1] (the same l_{j+1}
 * serves the back substitution). The dot product then runs while the previous row is still being
 * solved, and a row waits on the one before it for a multiply-add and a multiply instead of a whole
 * dot product: with one column (the chord's solves) the rows are a latency-bound chain. With four
 * columns or more the columns keep the core busy instead, and one sum per column is faster. */
RK_CLONES static int rk_lowrank_solve_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { m = RK_M, n = RK_N, k = RK_K, project = RK_PROJECT };
  casadi_real z0[n * m], z1[(n + 1) * m], z2[m * k], z3[n * k], x0[m * k], t[n * k], r[n * k];
  casadi_real ahead[m], prev[k];
  const casadi_real* ut = rk_input(arg[0], z0, n * m);
  const casadi_real* f = rk_input(arg[1], z1, (n + 1) * m);
  const casadi_real* b = rk_input(arg[project ? 3 : 2], z2, m * k);
  const casadi_real* nq = project ? rk_input(arg[2], z3, n * k) : 0;
  casadi_real* x = res[0] ? res[0] : x0;
  int i, j, c;
  for (i = 0; i < n * k; ++i) t[i] = r[i] = 0.0;
  for (j = 0; j < m; ++j) { /* t holds rows 0 .. j-2 */
    const casadi_real *u = ut + (long)j * n, *w = f + (long)j * (n + 1);
    casadi_real acc[k], odd[k];
    RK_UNROLL
    for (c = 0; c < k; ++c) {
      acc[c] = b[(long)c * m + j];
      odd[c] = 0.0;
    }
    if (project) {
      RK_UNROLL
      for (c = 0; c < k; ++c) {
        RK_UNROLL
        for (i = 0; i < n; ++i) acc[c] += u[i] * nq[c * n + i];
      }
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) { /* with few columns, two partial sums halve the dot product's chain */
      casadi_real* part = k < 4 && i % 2 ? odd : acc;
      RK_UNROLL
      for (c = 0; c < k; ++c) part[c] -= u[i] * t[i * k + c];
    }
    if (j) {
      const casadi_real* w_prev = w - (n + 1);
      casadi_real l = 0.0;
      RK_UNROLL
      for (i = 0; i < n; ++i) l += u[i] * w_prev[i];
      ahead[j] = l;
      RK_UNROLL
      for (c = 0; c < k; ++c) acc[c] = (acc[c] + odd[c] - l * prev[c]) * w[n];
      RK_UNROLL
      for (i = 0; i < n; ++i) {
        RK_UNROLL
        for (c = 0; c < k; ++c) t[i * k + c] += w_prev[i] * prev[c];
      }
    } else {
      RK_UNROLL
      for (c = 0; c < k; ++c) acc[c] = (acc[c] + odd[c]) * w[n];
    }
    RK_UNROLL
    for (c = 0; c < k; ++c) x[(long)c * m + j] = prev[c] = acc[c];
  }
  for (j = m - 1; j >= 0; --j) { /* r holds rows j+2 .. m-1 */
    const casadi_real* w = f + (long)j * (n + 1);
    casadi_real acc[k], odd[k];
    RK_UNROLL
    for (c = 0; c < k; ++c) {
      acc[c] = x[(long)c * m + j];
      odd[c] = 0.0;
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) {
      casadi_real* part = k < 4 && i % 2 ? odd : acc;
      RK_UNROLL
      for (c = 0; c < k; ++c) part[c] -= w[i] * r[i * k + c];
    }
    if (j + 1 < m) {
      const casadi_real* u_next = ut + (long)(j + 1) * n;
      casadi_real l = ahead[j + 1];
      RK_UNROLL
      for (c = 0; c < k; ++c) acc[c] = (acc[c] + odd[c] - l * prev[c]) * w[n];
      RK_UNROLL
      for (i = 0; i < n; ++i) {
        RK_UNROLL
        for (c = 0; c < k; ++c) r[i * k + c] += u_next[i] * prev[c];
      }
    } else {
      RK_UNROLL
      for (c = 0; c < k; ++c) acc[c] = (acc[c] + odd[c]) * w[n];
    }
    RK_UNROLL
    for (c = 0; c < k; ++c) x[(long)c * m + j] = prev[c] = acc[c];
  }
  RK_UNROLL
  for (i = 0; i < n; ++i) { /* the first row's share */
    RK_UNROLL
    for (c = 0; c < k; ++c) r[i * k + c] += ut[i] * prev[c];
  }
  if (res[1])
    for (c = 0; c < k; ++c)
      for (i = 0; i < n; ++i) res[1][c * n + i] = r[i * k + c];
  return 0;
}

/* @polar
 * (X) -> (N, defect): the polar factor of X (nz x k) after RK_IT Newton-Schulz steps run on the
 * k x k Gram matrix (roscom_opt.compact._polar): G = X^T X, M_i = 1.5 I - 0.5 G_i,
 * P_{i+1} = P_i M_i, G_{i+1} = M_i G_i M_i; N = X P; the defect max |N^T N - I|. */
RK_CLONES static int rk_polar_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { nz = RK_NZ, k = RK_K, iterations = RK_IT };
  casadi_real z0[nz * k], n0[nz * k], xt[nz * k], g[k * k], p[k * k], mm[k * k], tmp[k * k];
  const casadi_real* x = rk_input(arg[0], z0, nz * k);
  casadi_real* out = res[0] ? res[0] : n0;
  int i, it;
  rk_gram(x, xt, g, nz, k); /* G = X^T X */
  for (i = 0; i < k * k; ++i) p[i] = 0.0; /* P = I where there are no iterations */
  for (i = 0; i < k; ++i) p[i * k + i] = 1.0;
  for (it = 0; it < iterations; ++it) {
    for (i = 0; i < k * k; ++i) mm[i] = -0.5 * g[i];
    for (i = 0; i < k; ++i) mm[i * k + i] += 1.5;
    if (it) { /* P = P M; the first P is M itself, as in the definition */
      rk_product(p, mm, tmp, k, k, k, 0);
      for (i = 0; i < k * k; ++i) p[i] = tmp[i];
    } else {
      for (i = 0; i < k * k; ++i) p[i] = mm[i];
    }
    if (it + 1 == iterations) break;
    rk_product(g, mm, tmp, k, k, k, 0); /* G = M (G M) */
    rk_product(mm, tmp, g, k, k, k, 0);
  }
  rk_product(x, p, out, nz, k, k, 0); /* N = X P */
  rk_gram(out, xt, g, nz, k); /* the defect from N^T N, formed as G was */
  if (res[1]) res[1][0] = rk_defect(g, k);
  return 0;
}

/* @rowspace_polar
 * (J, L, damping, N_prev) -> (N, defect): N_prev projected onto the null space of J (m x nz) and its
 * polar factor after RK_IT Newton-Schulz steps, run on m x m matrices (roscom_opt.compact._rowspace_polar).
 * L is the packed factor of J J^T + damping I (column j holds L[j][j], L[j+1][j], ...). With
 * Y = (L L^T)^{-1} J N_prev and C = Y Y^T, the projection is X = N_prev - J^T Y, every iterate is
 * I + Y^T T Y, held as T: X^T X as -(J J^T + 2 damping I), a product as T + U + T C U, M_i = 1.5 I - 0.5 G_i
 * as -0.5 T(G_i). N = X + ((X Y^T) P) Y; the defect max |N^T N - I|. */
/* out = T + U + T C U: the T of the product of the matrices that T and U stand for. */
RK_INLINE void rk_rowspace_product_RK_SIZES(const casadi_real* t, const casadi_real* u, const casadi_real* c,
                                           casadi_real* scratch, casadi_real* out) {
  enum { m = RK_M };
  int i;
  rk_product(t, c, scratch, m, m, m, 0);
  rk_product(scratch, u, out, m, m, m, 0);
  RK_UNROLL
  for (i = 0; i < m * m; ++i) out[i] += t[i] + u[i];
}

RK_CLONES static int rk_rowspace_polar_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { m = RK_M, nz = RK_NZ, k = RK_K, iterations = RK_IT };
  casadi_real z0[m * nz], z1[m * m], z3[nz * k], n0[nz * k];
  casadi_real jt[nz * m], y[m * k], yt[k * m], x[nz * k], wide[nz * k], tall[nz * m], tall2[nz * m];
  casadi_real c[m * m], g[m * m], p[m * m], mm[m * m], t1[m * m], t2[m * m], gram[k * k];
  const casadi_real* J = rk_input(arg[0], z0, m * nz);
  const casadi_real* L = rk_input(arg[1], z1, m * m);
  const casadi_real* N_prev = rk_input(arg[3], z3, nz * k);
  casadi_real damping = arg[2] ? arg[2][0] : 0.0;
  casadi_real* out = res[0] ? res[0] : n0;
  int i, j, col, it;
  rk_product(J, N_prev, y, m, nz, k, 0); /* Y = (L L^T)^{-1} (J N_prev), column by column */
  for (col = 0; col < k; ++col) {
    casadi_real* b = y + (long)col * m;
    for (j = 0; j < m; ++j) {
      const casadi_real* lj = L + (long)j * m;
      b[j] /= lj[0];
      for (i = j + 1; i < m; ++i) b[i] -= lj[i - j] * b[j];
    }
    for (j = m - 1; j >= 0; --j) {
      const casadi_real* lj = L + (long)j * m;
      casadi_real acc = b[j];
      for (i = j + 1; i < m; ++i) acc -= lj[i - j] * b[i];
      b[j] = acc / lj[0];
    }
  }
  rk_transpose(J, jt, m, nz);
  rk_product(jt, y, wide, nz, m, k, 0); /* X = N_prev - J^T Y */
  for (i = 0; i < nz * k; ++i) x[i] = N_prev[i] - wide[i];
  rk_transpose(y, yt, m, k);
  rk_product(y, yt, c, m, k, m, 0); /* C = Y Y^T */
  rk_product(J, jt, g, m, nz, m, 0); /* T(X^T X) = -(J J^T + 2 damping I) */
  for (i = 0; i < m * m; ++i) g[i] = -g[i];
  for (i = 0; i < m; ++i) g[i * m + i] -= 2.0 * damping;
  for (i = 0; i < m * m; ++i) p[i] = 0.0; /* T(I) = 0 where there are no iterations */
  for (it = 0; it < iterations; ++it) {
    for (i = 0; i < m * m; ++i) mm[i] = -0.5 * g[i];
    if (it) { /* P = P M; the first P is M itself, as in the definition */
      rk_rowspace_product_RK_SIZES(p, mm, c, t1, t2);
      for (i = 0; i < m * m; ++i) p[i] = t2[i];
    } else {
      for (i = 0; i < m * m; ++i) p[i] = mm[i];
    }
    if (it + 1 == iterations) break;
    rk_rowspace_product_RK_SIZES(g, mm, c, t1, t2); /* G = M (G M) */
    rk_rowspace_product_RK_SIZES(mm, t2, c, t1, g);
  }
  rk_product(x, yt, tall, nz, k, m, 0); /* N = X + ((X Y^T) P) Y */
  rk_product(tall, p, tall2, nz, m, m, 0);
  rk_product(tall2, y, wide, nz, m, k, 0);
  for (i = 0; i < nz * k; ++i) out[i] = x[i] + wide[i];
  rk_gram(out, wide, gram, nz, k);
  if (res[1]) res[1][0] = rk_defect(gram, k);
  return 0;
}
