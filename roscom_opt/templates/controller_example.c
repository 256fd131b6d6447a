/* main.c: a closed loop around the @NAME@ controller, and the harness that checks it.
 *
 * Build: make             (or make sanitize: the same under AddressSanitizer and UBSan)
 * Use:   ./controller [--steps N] [--actions FILE] [--commands FILE] [--bench] [--qp]
 *   Starts at the system file's q0/dq0/x0/p0 and runs N steps (default 1000) of the exact plant
 *   (q += dt u at the velocity level; the zero-order-hold double integrator at the acceleration
 *   level; x moves at dx0). The actions come from FILE (raw doubles, @NAME@_ACTION_DIM a step,
 *   reused from the start when it runs out) or, without one, from a fixed pseudo-random
 *   sequence in [-1, 1]. --commands writes every step's u (raw doubles, @NAME@_NQ a step).
 *   --bench prints the mean ns per @NAME@_step. QP mode (the system file's mode="qp", or --qp) projects
 *   each step's command by @NAME@_project with the file's qp_gamma and qp_tolerance, and where the
 *   projection has no solution does what its qp_fallback says (@NAME@_qp_fallback). Prints the return
 *   codes seen.
 *
 * Everything is allocated before the loop; the loop itself allocates nothing. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "@NAME@_controller.h"

#define NQ @NAME@_NQ
#define NX @NAME@_NX
#define AD @NAME@_ACTION_DIM

static double uniform(unsigned long long* state) { /* xorshift64*, mapped to [-1, 1] */
  *state ^= *state >> 12;
  *state ^= *state << 25;
  *state ^= *state >> 27;
  return (double)((*state * 2685821657736338717ULL) >> 11) / 4503599627370496.0 - 1.0;
}

int main(int argc, char** argv) {
  static @NAME@_workspace ws; /* static: large systems' workspaces outgrow a thread's stack */
  static double actions[4096 * @NAME@_DIM_(AD)];
  double q[@NAME@_DIM_(NQ)], dq[@NAME@_DIM_(NQ)], x[@NAME@_DIM_(NX)], u[@NAME@_DIM_(NQ)];
  double alpha[@NAME@_DIM_(AD)];
  long steps = 1000, n_actions = 0, k, warnings[32] = {0};
  const char *actions_path = NULL, *commands_path = NULL;
  long projected = 0, empty = 0;
  int bench = 0, qp = @NAME@_qp, i, rc;
  unsigned long long state = 88172645463325252ULL;
  FILE* commands = NULL;
  struct timespec t0, t1;
  double ns = 0.0;

  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--steps") == 0 && i + 1 < argc) steps = atol(argv[++i]);
    else if (strcmp(argv[i], "--actions") == 0 && i + 1 < argc) actions_path = argv[++i];
    else if (strcmp(argv[i], "--commands") == 0 && i + 1 < argc) commands_path = argv[++i];
    else if (strcmp(argv[i], "--bench") == 0) bench = 1;
    else if (strcmp(argv[i], "--qp") == 0) qp = 1;
    else {
      fprintf(stderr, "usage: %s [--steps N] [--actions FILE] [--commands FILE] [--bench] [--qp]\n", argv[0]);
      return 2;
    }
  }
  if (actions_path) {
    FILE* f = fopen(actions_path, "rb");
    if (!f) {
      fprintf(stderr, "cannot open %s\n", actions_path);
      return 2;
    }
    n_actions = (long)(fread(actions, sizeof(double) * @NAME@_DIM_(AD), 4096, f));
    fclose(f);
    if (n_actions == 0) {
      fprintf(stderr, "%s holds no complete action (%d doubles)\n", actions_path, AD);
      return 2;
    }
  }
  if (commands_path && !(commands = fopen(commands_path, "wb"))) {
    fprintf(stderr, "cannot open %s\n", commands_path);
    return 2;
  }
  memcpy(q, @NAME@_q0, sizeof(q));
  memcpy(dq, @NAME@_dq0, sizeof(dq));
  memcpy(x, @NAME@_x0, sizeof(x));
  rc = @NAME@_init(&ws, q, dq, x, @NAME@_p0);
  if (rc < 0) {
    fprintf(stderr, "init failed: %d (argument %d)\n", rc, ws.diagnostics.bad_argument);
    return 1;
  }
  if (rc & @NAME@_WARN_START_OUTSIDE)
    fprintf(stderr, "the start is outside the tightened set by %g\n", ws.diagnostics.start_violation);

  for (k = 0; k < steps; ++k) {
    for (i = 0; i < AD; ++i) alpha[i] = n_actions ? actions[(k % n_actions) * AD + i] : uniform(&state);
    if (bench) clock_gettime(CLOCK_MONOTONIC, &t0);
    rc = @NAME@_step(&ws, alpha, q, dq, x, @NAME@_dx0, @NAME@_p0, u);
    if (bench) {
      clock_gettime(CLOCK_MONOTONIC, &t1);
      ns += (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
    }
    if (rc < 0) {
      fprintf(stderr, "step %ld failed: %d (argument %d)\n", k, rc, ws.diagnostics.bad_argument);
      return 1;
    }
    for (i = 0; i < 5; ++i) warnings[i] += (rc >> i) & 1;
    if (qp) {
      rc = @NAME@_project(&ws, @NAME@_qp_gamma, @NAME@_qp_tolerance, u);
      if ((rc == @NAME@_ERR_QP_INFEASIBLE || rc == @NAME@_ERR_QP_ITERATIONS) && @NAME@_qp_fallback != 2) {
        empty += 1;
        for (i = 0; @NAME@_qp_fallback == 1 && i < NQ; ++i) { /* a stop: rest, or brake as hard as allowed */
          double brake = -dq[i] / ws.params.dt, limit = ws.params.acceleration_limit[i];
          u[i] = @NAME@_ACCELERATION ? (brake > limit ? limit : brake < -limit ? -limit : brake) : 0.0;
        }
      } else if (rc < 0) {
        fprintf(stderr, "step %ld: the projection failed: %d\n", k, rc);
        return 1;
      }
      projected += rc == @NAME@_PROJECTED;
    }
    if (commands && fwrite(u, sizeof(double), NQ, commands) != (size_t)NQ) {
      fprintf(stderr, "cannot write %s\n", commands_path);
      return 1;
    }
    for (i = 0; i < NQ; ++i) { /* the exact plant of a command held for dt */
      double dt = ws.params.dt;
      if (@NAME@_ACCELERATION) {
        q[i] = q[i] + dt * dq[i] + 0.5 * dt * dt * u[i];
        dq[i] = dq[i] + dt * u[i];
      } else {
        q[i] = q[i] + dt * u[i];
        dq[i] = u[i];
      }
    }
    for (i = 0; i < NX; ++i) x[i] = x[i] + ws.params.dt * @NAME@_dx0[i];
  }
  if (commands) fclose(commands);
  printf("%ld steps; warnings: basis reset %ld, rank deficient %ld, box binding %ld, cascade restart %ld\n",
         steps, warnings[0], warnings[1], warnings[2], warnings[3]);
  if (qp) printf("QP mode: %ld commands projected, %ld projections without a solution\n", projected, empty);
  if (bench && steps > 0) printf("%.1f ns per step\n", ns / (double)steps);
  return 0;
}
