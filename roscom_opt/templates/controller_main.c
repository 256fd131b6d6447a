/* A driver of one roscom_opt generated Function (the C controller is `roscom codegen --controller`).
 *
 * Build: make            (see the Makefile beside this file)
 * Use:   ./controller < inputs.txt      reads every input of FN (its nonzeros, in the
 *                                        Function's input order, column-major), calls FN
 *                                        once and prints every output, one per line.
 *        ./controller --bench N < inputs.txt
 *                                        calls FN N times and prints the mean ns per call.
 *
 * Memory is allocated once, before the loop, as a real-time controller would. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "@HEADER@"

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define FN @FUNCTION@
#define FN_(suffix) CAT(FN, suffix)

/* CasADi's sparsity pattern: {nrow, ncol, colind..., row...}, or {nrow, ncol, 1}
 * when dense (a real colind always starts with 0). */
static casadi_int nnz(const casadi_int* sp) {
  casadi_int ncol = sp[1];
  return sp[2] == 1 ? sp[0] * ncol : sp[2 + ncol];
}

int main(int argc, char** argv) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i, k;
  long calls = 0;
  if (argc == 3 && strcmp(argv[1], "--bench") == 0) calls = atol(argv[2]);
  FN_(_work)(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real** arg = calloc(sz_arg, sizeof(*arg));
  casadi_real** res = calloc(sz_res, sizeof(*res));
  casadi_int* iw = calloc(sz_iw > 0 ? sz_iw : 1, sizeof(*iw));
  casadi_real* w = calloc(sz_w > 0 ? sz_w : 1, sizeof(*w));
  casadi_int n_in = FN_(_n_in)(), n_out = FN_(_n_out)();
  for (i = 0; i < n_in; ++i) {
    casadi_int n = nnz(FN_(_sparsity_in)(i));
    casadi_real* buf = calloc(n > 0 ? n : 1, sizeof(*buf));
    for (k = 0; k < n; ++k) {
      if (scanf("%lf", &buf[k]) != 1) {
        fprintf(stderr, "missing value %ld of input %s\n", (long)k, FN_(_name_in)(i));
        return 2;
      }
    }
    arg[i] = buf;
  }
  for (i = 0; i < n_out; ++i) {
    casadi_int n = nnz(FN_(_sparsity_out)(i));
    res[i] = calloc(n > 0 ? n : 1, sizeof(casadi_real));
  }
  if (calls > 0) {
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long c = 0; c < calls; ++c) FN(arg, res, iw, w, 0);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ns = (t1.tv_sec - t0.tv_sec) * 1e9 + (t1.tv_nsec - t0.tv_nsec);
    printf("%.3f ns/call over %ld calls\n", ns / calls, calls);
    return 0;
  }
  if (FN(arg, res, iw, w, 0) != 0) {
    fprintf(stderr, "%s failed\n", "FN");
    return 1;
  }
  for (i = 0; i < n_out; ++i) {
    casadi_int n = nnz(FN_(_sparsity_out)(i));
    printf("%s", FN_(_name_out)(i));
    for (k = 0; k < n; ++k) printf(" %.17g", res[i][k]);
    printf("\n");
  }
  return 0;
}
