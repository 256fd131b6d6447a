/* fault_harness.c: fault injection against a generated controller named fh (tests/test_faults.py builds it).
 *
 * Two workspaces start alike and step with the same actions on the exact plant. One of them is fed
 * faults (NaN, inf and huge states, NaN and out-of-range actions, NULL pointers, offsets that are not
 * finite or that empty the set); every refused call must return a negative code, leave u untouched and
 * leave the carried state byte for byte as the twin's, and the two must then command bit-identically.
 * An action outside [-1, 1] must command as its clip and set the clipping bit. Exits 0 when all hold. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fh_controller.h"

#define NQ fh_NQ
#define NR fh_N_ROWS
#define AD fh_ACTION_DIM

static fh_workspace ws, twin;
static double q[NQ], dq[NQ], x[fh_DIM_(fh_NX)];
static unsigned long long seed = 88172645463325252ULL;
static int failures = 0;

static double uniform(void) {
  seed ^= seed >> 12;
  seed ^= seed << 25;
  seed ^= seed >> 27;
  return (double)((seed * 2685821657736338717ULL) >> 11) / 4503599627370496.0 - 1.0;
}

static void check(int ok, const char* what) {
  if (!ok) {
    fprintf(stderr, "FAILED: %s\n", what);
    ++failures;
  }
}

/* The carried members, compared byte for byte (the scratch and the last status may differ). */
static int same_state(const char* fault) {
  static const char* names[] = {"q", "s", "N_prev", "psi_prev", "predicted_prev", "q_predicted_prev", "margin",
                                "innovation_sums", "offsets", "r", "tracking_cap"};
  size_t i;
  int same = 1;
  for (i = 0; i < sizeof(names) / sizeof(names[0]); ++i) {
    long n = 0;
    double* a = (double*)fh_member(&ws, names[i], &n);
    double* b = (double*)fh_member(&twin, names[i], &n);
    if (memcmp(a, b, sizeof(double) * (size_t)n) != 0) {
      fprintf(stderr, "after %s: %s changed\n", fault, names[i]);
      same = 0;
    }
  }
  if (ws.diagnostics.steps != twin.diagnostics.steps || ws.innovation_count != twin.innovation_count ||
      ws.has_prediction != twin.has_prediction || ws.ready != twin.ready) {
    fprintf(stderr, "after %s: counters changed\n", fault);
    same = 0;
  }
  return same;
}

/* n steps of both workspaces; alpha scaled by `scale` for ws, clipped for the twin. */
static void steps(int n, double scale) {
  double alpha[fh_DIM_(AD)], clipped[fh_DIM_(AD)], u[NQ], v[NQ];
  int k, i, rc, rc_twin;
  for (k = 0; k < n; ++k) {
    for (i = 0; i < AD; ++i) {
      alpha[i] = scale * uniform();
      clipped[i] = fmin(fmax(alpha[i], -1.0), 1.0);
    }
    rc = fh_step(&ws, alpha, q, dq, x, fh_dx0, fh_p0, u);
    rc_twin = fh_step(&twin, clipped, q, dq, x, fh_dx0, fh_p0, v);
    check(rc >= 0 && rc_twin >= 0, "a good step succeeds");
    check(memcmp(u, v, sizeof(u)) == 0, "the layers command bit-identically");
    if (scale > 1.0) check((rc & fh_WARN_ACTION_CLIPPED) != 0, "a clipped action is flagged");
    for (i = 0; i < NQ; ++i) {
      double dt = ws.params.dt;
      if (fh_ACCELERATION) {
        q[i] += dt * dq[i] + 0.5 * dt * dt * u[i];
        dq[i] += dt * u[i];
      } else {
        q[i] += dt * u[i];
      }
    }
  }
}

int main(void) {
  double bad[NQ], alpha[fh_DIM_(AD)], u[NQ], r[fh_DIM_(NR)];
  const double sentinel = 12345.0;
  int i, j, faults = 0;
  memcpy(q, fh_q0, sizeof(q));
  memcpy(dq, fh_dq0, sizeof(dq));
  memcpy(x, fh_x0, sizeof(x));
  check(fh_init(&ws, q, dq, x, fh_p0) >= 0 && fh_init(&twin, q, dq, x, fh_p0) >= 0, "init");
  steps(60, 1.0);
  for (j = 0; j < 9; ++j) { /* each fault, then steps that must match the twin's */
    int rc = 0;
    const char* name = "";
    for (i = 0; i < NQ; ++i) bad[i] = q[i];
    for (i = 0; i < AD; ++i) alpha[i] = 0.3;
    for (i = 0; i < NQ; ++i) u[i] = sentinel;
    switch (j) {
      case 0: name = "NaN q"; bad[0] = NAN; rc = fh_step(&ws, alpha, bad, dq, x, fh_dx0, fh_p0, u); break;
      case 1: name = "inf q"; bad[NQ - 1] = INFINITY; rc = fh_step(&ws, alpha, bad, dq, x, fh_dx0, fh_p0, u); break;
      case 2: name = "huge q"; bad[0] = 1e200; rc = fh_step(&ws, alpha, bad, dq, x, fh_dx0, fh_p0, u); break;
      case 3: name = "NaN alpha"; alpha[0] = NAN; rc = fh_step(&ws, alpha, q, dq, x, fh_dx0, fh_p0, u); break;
      case 4: name = "NULL q"; rc = fh_step(&ws, alpha, NULL, dq, x, fh_dx0, fh_p0, u); break;
      case 5: name = "NULL u"; rc = fh_step(&ws, alpha, q, dq, x, fh_dx0, fh_p0, NULL); break;
      case 6:
        name = "NaN offsets";
        memcpy(r, ws.params.offsets, sizeof(r));
        r[0] = NAN;
        rc = fh_set_offsets(&ws, r);
        break;
      case 7: /* every slack row's bound 1e3 below where any configuration reaches */
        name = "emptying offsets";
        memcpy(r, ws.params.offsets, sizeof(r));
        for (i = 0; i < NR; ++i) r[i] -= 1e3;
        rc = fh_set_offsets(&ws, r);
        check(rc == fh_ERR_INFEASIBLE, "offsets that empty the set are refused as infeasible");
        break;
      case 8: name = "huge q at reset"; bad[0] = 1e200; rc = fh_reset(&ws, bad, dq, x, fh_dx0, fh_p0); break;
    }
    ++faults;
    if (rc >= 0) fprintf(stderr, "%s: returned %d\n", name, rc);
    check(rc < 0, "a fault is refused with a negative code");
    for (i = 0; i < NQ; ++i) check(u[i] == sentinel, "u is untouched by a refused step");
    check(same_state(name), "a refused call leaves the carried state as it was");
    steps(40, 1.0);
  }
  steps(60, 1e300); /* out of range: commands as the clip, flagged */
  check(ws.diagnostics.actions_clipped == 60 && twin.diagnostics.actions_clipped == 0, "clipped steps are counted");
  memcpy(r, ws.params.offsets, sizeof(r));
  check(fh_set_offsets(&ws, r) == 0, "offsets that leave the set its points are taken");
  if (failures) return 1;
  printf("fault harness: %d faults refused without a change; the twins agreed bit for bit\n", faults);
  return 0;
}
