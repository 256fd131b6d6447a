/* The @NAME@ controller's projection solver alone (NAME_project's), on given QPs: for roscom_opt's tests and
 * benchmarks/qp_projection.py (roscom_opt.controller.ProjectionHarness). Reads problems.bin (per problem:
 * A, N_ROWS x NQ row-major, then lower and upper, NQ + N_ROWS each) and writes solutions.bin (per problem:
 * the return code, the solve's wall time in ns, then d). */
#include <stdio.h>
#include <time.h>

#include "@NAME@_controller.c"

int main(void) {
  static @NAME@_workspace ws; /* static: large systems' workspaces outgrow a thread's stack */
  FILE* in = fopen("problems.bin", "rb");
  FILE* out = fopen("solutions.bin", "wb");
  if (!in || !out) return 2;
  while (fread(ws.qp_A, sizeof(double), NR * NQ, in) == (size_t)(NR * NQ)) {
    struct timespec t0, t1;
    double result[2];
    if (fread(ws.qp_lower, sizeof(double), NQ + NR, in) != (size_t)(NQ + NR)) return 2;
    if (fread(ws.qp_upper, sizeof(double), NQ + NR, in) != (size_t)(NQ + NR)) return 2;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    result[0] = qp_solve(&ws, 1e-9);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    result[1] = (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
    if (fwrite(result, sizeof(double), 2, out) != 2 || fwrite(ws.qp_d, sizeof(double), NQ, out) != (size_t)NQ)
      return 2;
  }
  fclose(in);
  fclose(out);
  return 0;
}
