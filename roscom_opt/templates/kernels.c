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

#define RK_BLOCK 1e-4 /* roscom_opt.compact.BLOCK_THRESHOLD */

/* g^{-1} for symmetric g >= I (n x n, column-major), as roscom_opt.compact._spd_inverse: the Cholesky
 * factor R (every pivot at least 1), Z = R^{-1}, then Z^T Z, formed on and below the diagonal and mirrored;
 * every sum a dot product in index order, as the definition's. */
RK_INLINE void rk_spd_inverse(const casadi_real* g, casadi_real* out, long n, casadi_real* r, casadi_real* z) {
  long i, j, a, c;
  for (j = 0; j < n; ++j) {
    casadi_real dot = 0.0;
    for (a = 0; a < j; ++a) dot += r[a * n + j] * r[a * n + j];
    r[j * n + j] = sqrt(g[j * n + j] - dot);
    for (i = j + 1; i < n; ++i) {
      dot = 0.0;
      for (a = 0; a < j; ++a) dot += r[a * n + i] * r[a * n + j];
      r[j * n + i] = (g[j * n + i] - dot) / r[j * n + j];
    }
  }
  for (c = 0; c < n; ++c) {
    z[c * n + c] = 1.0 / r[c * n + c];
    for (i = c + 1; i < n; ++i) {
      casadi_real dot = 0.0;
      for (a = c; a < i; ++a) dot += r[a * n + i] * z[c * n + a];
      z[c * n + i] = -dot / r[i * n + i];
    }
  }
  for (j = 0; j < n; ++j)
    for (i = j; i < n; ++i) {
      casadi_real dot = 0.0;
      for (a = i; a < n; ++a) dot += z[i * n + a] * z[j * n + a];
      out[j * n + i] = out[i * n + j] = dot;
    }
}

/* out = M in, M (n x n) with its columns ld apart, in and out n x k held row by row (k contiguous); each entry
 * summed over M's columns in order. */
RK_INLINE void rk_inverse_times(const casadi_real* mat, long ld, const casadi_real* in, casadi_real* out, long n,
                                long k) {
  long i, a, c;
  for (i = 0; i < n * k; ++i) out[i] = 0.0;
  for (a = 0; a < n; ++a) {
    RK_UNROLL
    for (i = 0; i < n; ++i) {
      casadi_real mia = mat[a * ld + i];
      RK_UNROLL
      for (c = 0; c < k; ++c) out[i * k + c] += mia * in[a * k + c];
    }
  }
}

/* One held row of a substitution, its k columns side by side: y = (y - a . s) * scale, then s += c y
 * (forward: a = u_j, c = w_j; back: a = w_j, c = u_j; s n x k held row by row). */
RK_INLINE void rk_substitution_row(const casadi_real* a, const casadi_real* c, casadi_real* s, casadi_real* y,
                                   casadi_real scale, long n, long k) {
  long i, col;
  RK_UNROLL
  for (i = 0; i < n; ++i) {
    RK_UNROLL
    for (col = 0; col < k; ++col) y[col] -= a[i] * s[i * k + col];
  }
  RK_UNROLL
  for (col = 0; col < k; ++col) y[col] *= scale;
  RK_UNROLL
  for (i = 0; i < n; ++i) {
    RK_UNROLL
    for (col = 0; col < k; ++col) s[i * k + col] += c[i] * y[col];
  }
}

/* @lowrank_factor
 * (U^T, d, damping) -> (F, smallest pivot): the factor of A = U U^T + diag(d) + damping I (U is m x n,
 * roscom_opt.compact._lowrank_factor). With dl_j = d_j + damping, the rows where dl_j > RK_BLOCK (1 + |u_j|^2)
 * form the block: G = I + sum u_j u_j^T / dl_j, then M_0 = G^{-1} (rk_spd_inverse). The others are held,
 * factored in order: v_j = M_j u_j, p_j^2 = dl_j + u_j . v_j, w_j = v_j / p_j, M_{j+1} = M_j - w_j w_j^T; a
 * pivot at or below the floor drops its column (w_j = 0), as the semi-definite Cholesky does. F holds
 * [w_j; c_j; blocked_j] in column j < m, c_j = 1 / dl_j in the block and 1 / p_j elsewhere (the definition
 * holds dl_j and p_j: F is only passed from this kernel to the solves, which multiply), and G^{-1} after.
 * The block's rows are independent multiply-adds, m n^2 of them; only the held rows are a chain. */
RK_CLONES static int rk_lowrank_factor_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { m = RK_M, n = RK_N, h = n + 2 };
  casadi_real z0[n * m], z1[m], G[n * n], M[n * n], R[n * n], Z[n * n], f0[h * (m + n)], smallest = 0.0;
  const casadi_real* ut = rk_input(arg[0], z0, n * m);
  const casadi_real* d = rk_input(arg[1], z1, m);
  casadi_real damping = arg[2] ? arg[2][0] : 0.0;
  casadi_real* f = res[0] ? res[0] : f0;
  casadi_real* m0 = f + (long)m * h; /* G^{-1}'s columns, h apart */
  int i, a, j;
  for (i = 0; i < n * n; ++i) G[i] = 0.0;
  for (i = 0; i < n; ++i) G[i * n + i] = 1.0;
  for (j = 0; j < m; ++j) {
    const casadi_real* u = ut + (long)j * n;
    casadi_real* col = f + (long)j * h;
    casadi_real dl = d[j] + damping, norm = 0.0;
    RK_UNROLL
    for (i = 0; i < n; ++i) norm += u[i] * u[i];
    col[n + 1] = dl > RK_BLOCK * (1.0 + norm);
    if (col[n + 1] != 0.0) {
      casadi_real weight = 1.0 / dl;
      RK_UNROLL
      for (i = 0; i < n; ++i) col[i] = 0.0;
      col[n] = weight;
      RK_UNROLL
      for (a = 0; a < n; ++a) {
        RK_UNROLL
        for (i = 0; i < n; ++i) G[a * n + i] += u[i] * weight * u[a];
      }
    }
  }
  rk_spd_inverse(G, M, n, R, Z);
  for (a = 0; a < n; ++a) {
    RK_UNROLL
    for (i = 0; i < n; ++i) m0[(long)a * h + i] = M[a * n + i];
    m0[(long)a * h + n] = m0[(long)a * h + n + 1] = 0.0;
  }
  for (j = 0; j < m; ++j) {
    const casadi_real* u = ut + (long)j * n;
    casadi_real* col = f + (long)j * h;
    casadi_real dl = d[j] + damping, w[n], uv = 0.0, pivot2, p;
    if (col[n + 1] != 0.0) {
      p = sqrt(dl);
      smallest = j ? fmin(smallest, p) : p;
      continue;
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) w[i] = 0.0;
    RK_UNROLL
    for (a = 0; a < n; ++a) {
      RK_UNROLL
      for (i = 0; i < n; ++i) w[i] += M[a * n + i] * u[a];
    }
    RK_UNROLL
    for (i = 0; i < n; ++i) uv += u[i] * w[i];
    pivot2 = dl + uv;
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
    for (i = 0; i < n; ++i) col[i] = w[i];
    col[n] = 1.0 / p;
    smallest = j ? fmin(smallest, p) : p;
  }
  if (res[1]) res[1][0] = smallest;
  return 0;
}

/* @lowrank_solve
 * (U^T, F, B) -> (X, U^T X) with A X = B, F from the factor (roscom_opt.compact._lowrank_solve): block
 * elimination, t = G^{-1} sum_block u_j b_j / dl_j; the held rows' forward substitution
 * y_j = (b_j - u_j . s) / p_j, s += w_j y_j from s = t, and back substitution x_j = (y_j - w_j . r) / p_j,
 * r += u_j x_j from r = 0; U^T X = t + G^{-1} r; the block's rows x_j = (b_j - u_j . U^T X) / dl_j.
 * With RK_PROJECT, the inputs are (U^T, F, N_q, E N_s) and B = U N_q + E N_s (the projection's J N_prev).
 * s, r and the block's sums are held n x k row by row (k contiguous), so the columns of B are swept
 * together; the rows of the block are independent, and only the held rows wait on each other. */
RK_CLONES static int rk_lowrank_solve_RK_SIZES(const casadi_real** arg, casadi_real** res) {
  enum { m = RK_M, n = RK_N, k = RK_K, project = RK_PROJECT, h = n + 2 };
  casadi_real z0[n * m], z1[h * (m + n)], z2[m * k], z3[n * k], x0[m * k], bb[m * k], acc[n * k], t[n * k];
  casadi_real s[n * k], r[n * k], g[n * k];
  const casadi_real* ut = rk_input(arg[0], z0, n * m);
  const casadi_real* f = rk_input(arg[1], z1, h * (m + n));
  const casadi_real* b = rk_input(arg[project ? 3 : 2], z2, m * k);
  const casadi_real* nq = project ? rk_input(arg[2], z3, n * k) : 0;
  const casadi_real* m0 = f + (long)m * h;
  casadi_real* x = res[0] ? res[0] : x0;
  int i, a, j, c, held[m], n_held = 0;
  for (j = 0; j < m; ++j) { /* B's rows, k contiguous */
    const casadi_real* u = ut + (long)j * n;
    RK_UNROLL
    for (c = 0; c < k; ++c) bb[j * k + c] = b[(long)c * m + j];
    if (project) {
      RK_UNROLL
      for (c = 0; c < k; ++c) {
        casadi_real sum = 0.0;
        RK_UNROLL
        for (i = 0; i < n; ++i) sum += u[i] * nq[c * n + i];
        bb[j * k + c] += sum;
      }
    }
  }
  for (i = 0; i < n * k; ++i) acc[i] = r[i] = 0.0;
  for (j = 0; j < m; ++j) {
    const casadi_real *u = ut + (long)j * n, *col = f + (long)j * h;
    casadi_real q[k];
    if (col[n + 1] == 0.0) {
      held[n_held++] = j;
      continue;
    }
    RK_UNROLL
    for (c = 0; c < k; ++c) q[c] = bb[j * k + c] * col[n];
    RK_UNROLL
    for (i = 0; i < n; ++i) {
      RK_UNROLL
      for (c = 0; c < k; ++c) acc[i * k + c] += u[i] * q[c];
    }
  }
  rk_inverse_times(m0, h, acc, t, n, k); /* t = G^{-1} acc */
  for (i = 0; i < n * k; ++i) s[i] = t[i];
  for (a = 0; a < n_held; ++a) { /* forward over the held rows; y_j kept in x */
    const casadi_real *u = ut + (long)held[a] * n, *w = f + (long)held[a] * h;
    casadi_real y[k];
    RK_UNROLL
    for (c = 0; c < k; ++c) y[c] = bb[held[a] * k + c];
    rk_substitution_row(u, w, s, y, w[n], n, k);
    RK_UNROLL
    for (c = 0; c < k; ++c) x[(long)c * m + held[a]] = y[c];
  }
  for (a = n_held - 1; a >= 0; --a) { /* back over the held rows */
    const casadi_real *u = ut + (long)held[a] * n, *w = f + (long)held[a] * h;
    casadi_real y[k];
    RK_UNROLL
    for (c = 0; c < k; ++c) y[c] = x[(long)c * m + held[a]];
    rk_substitution_row(w, u, r, y, w[n], n, k);
    RK_UNROLL
    for (c = 0; c < k; ++c) x[(long)c * m + held[a]] = y[c];
  }
  rk_inverse_times(m0, h, r, g, n, k); /* U^T X = t + G^{-1} r */
  for (i = 0; i < n * k; ++i) g[i] = t[i] + g[i];
  for (j = 0; j < m; ++j) { /* the block's rows */
    const casadi_real *u = ut + (long)j * n, *col = f + (long)j * h;
    casadi_real y[k];
    if (col[n + 1] == 0.0) continue;
    RK_UNROLL
    for (c = 0; c < k; ++c) y[c] = bb[j * k + c];
    RK_UNROLL
    for (i = 0; i < n; ++i) {
      RK_UNROLL
      for (c = 0; c < k; ++c) y[c] -= u[i] * g[i * k + c];
    }
    RK_UNROLL
    for (c = 0; c < k; ++c) x[(long)c * m + j] = y[c] * col[n];
  }
  if (res[1])
    for (c = 0; c < k; ++c)
      for (i = 0; i < n; ++i) res[1][c * n + i] = g[i * k + c];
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
