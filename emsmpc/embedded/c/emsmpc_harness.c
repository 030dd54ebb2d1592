/* Times emsmpc's C step on a recorded sequence of samples, without Python.
 *
 *   emsmpc_harness INPUT OUTPUT
 *
 * INPUT (doubles, native byte order): the number of samples S, w_init (EMSMPC_NW),
 * u_last (EMSMPC_NU), then per sample q_ref and qd_ref ((EMSMPC_N + 1) EMSMPC_NQ each,
 * row-major), p (EMSMPC_NP, for the preparation), x_hat (EMSMPC_NX) and p_hat
 * (EMSMPC_NP, for the feedback).
 * OUTPUT (doubles): per sample u (EMSMPC_NU), the status, DAQP's iterations, the
 * preparation's and the feedback's wall time (s, CLOCK_MONOTONIC), and the
 * preparation's phases (EMSMPC_N_PHASES, s; see emsmpc_rti.h).
 */
#define _POSIX_C_SOURCE 200112L /* clock_gettime under -std=c99 */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "emsmpc_rti.h"

#define REF ((EMSMPC_N + 1) * EMSMPC_NQ)
#define PER_SAMPLE (2 * REF + EMSMPC_NP + EMSMPC_NX + EMSMPC_NP)
#define OUT_PER_SAMPLE (EMSMPC_NU + 4 + EMSMPC_N_PHASES)

static double now(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int read_all(FILE* f, double* v, size_t n) { return fread(v, sizeof(double), n, f) == n; }

int main(int argc, char** argv) {
  FILE *in, *out;
  double count, w_init[EMSMPC_NW], u_last[EMSMPC_NU], sample[PER_SAMPLE];
  double result[OUT_PER_SAMPLE];
  long k, n;
  int i;
  emsmpc_rti* s;
  if (argc != 3) {
    fprintf(stderr, "usage: %s INPUT OUTPUT\n", argv[0]);
    return 2;
  }
  in = fopen(argv[1], "rb");
  out = fopen(argv[2], "wb");
  if (!in || !out) {
    fprintf(stderr, "cannot open %s or %s\n", argv[1], argv[2]);
    return 2;
  }
  if (!read_all(in, &count, 1) || !read_all(in, w_init, EMSMPC_NW) ||
      !read_all(in, u_last, EMSMPC_NU)) {
    fprintf(stderr, "%s: truncated header\n", argv[1]);
    return 2;
  }
  n = (long)count;
  s = emsmpc_rti_create(w_init, u_last);
  if (!s) {
    fprintf(stderr, "out of memory\n");
    return 1;
  }
  for (k = 0; k < n; ++k) {
    double t0, t1, t2;
    const double *q_ref = sample, *qd_ref = sample + REF, *p = sample + 2 * REF;
    const double *x_hat = p + EMSMPC_NP, *p_hat = x_hat + EMSMPC_NX;
    int status;
    if (!read_all(in, sample, PER_SAMPLE)) {
      fprintf(stderr, "%s: truncated at sample %ld\n", argv[1], k);
      return 2;
    }
    t0 = now();
    status = emsmpc_rti_prepare(s, q_ref, qd_ref, p);
    t1 = now();
    if (status == EMSMPC_OK) status = emsmpc_rti_feedback(s, x_hat, p_hat, result);
    else emsmpc_rti_feedback(s, x_hat, p_hat, result);
    t2 = now();
    result[EMSMPC_NU] = status;
    result[EMSMPC_NU + 1] = emsmpc_rti_iterations(s);
    result[EMSMPC_NU + 2] = t1 - t0;
    result[EMSMPC_NU + 3] = t2 - t1;
    for (i = 0; i < EMSMPC_N_PHASES; ++i) result[EMSMPC_NU + 4 + i] = emsmpc_rti_phases(s)[i];
    fwrite(result, sizeof(double), OUT_PER_SAMPLE, out);
  }
  emsmpc_rti_free(s);
  fclose(in);
  fclose(out);
  return 0;
}
