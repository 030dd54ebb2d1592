/* emsmpc's RTI step in C (see emsmpc_rti.h).
 *
 * The generated CasADi function emsmpc_stage_data (emsmpc_step_gen.c) gives, at the
 * shifted linearisation point, every interval's dynamics and Jacobians and the cost
 * gradient. Here, per stage, LAPACK (or a tuned BLASFEO, EMSMPC_ELIMINATE_BLASFEO)
 * eliminates the collocation states (LU of dres/dz), which leaves the multiple-shooting
 * QP in the deviations (ds_k, du_k), s_k = (x_k, v_k) the state and the previous
 * control:
 *
 *   dx_{k+1} = A_k dx_k + B_k du_k + S_k dp + c_k,   dv_{k+1} = du_k + (u_k - v_{k+1}),
 *
 * (no S_k when the step is built without parameter sensitivities, EMSMPC_NPS = 0: the
 * SQP's, whose feedback has the preparation's parameters),
 * with the cost's constant Hessian blocks (emsmpc_data.h). s_0 is not a variable (the
 * estimate and the previous control): it enters b_0 and r_0. Then one of two routes
 * (EMSMPC_QP_HPIPM in emsmpc_dims.h):
 *
 * HPIPM's interior point (1): HPIPM condenses the stage QP partially onto EMSMPC_N2
 * blocks (the matrices in the preparation, the right-hand side in the feedback), the
 * activation bounds soft through slacks, and solves it by its Riccati IPM, warm-started
 * from the last solution.
 *
 * DAQP (0): HPIPM condenses this QP
 * onto the controls (all of it in the preparation; its right-hand side again in the
 * feedback, when dx_0 and dp are known) to the dense QP
 *
 *   min 1/2 du' H du + g' du   s.t.   lb <= du <= ub,   lg <= C du <= ug (soft rows).
 *
 * DAQP solves its least-distance form (y = R du, H = R'R), which LAPACK computes
 * (dpotrf, dtrtri, dtrmm, as the Python route does; measured on L5: DAQP's own
 * plain-loop factorisation 10 ms, BLASFEO's triangular solves in the casadi wheel's
 * generic build 12 ms, LAPACK 4 ms). DAQP is set up once (it allocates there), its rows
 * renormalised in place every preparation, and every solve starts from the last active
 * set.
 *
 * Either way HPIPM expands the solution onto the stages; the collocation states follow
 * from the elimination's M.
 */
#define _POSIX_C_SOURCE 200112L /* clock_gettime under -std=c99 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#ifdef EMSMPC_TIMING
#include <time.h>
#endif

#include "emsmpc_data.h"
#include "emsmpc_rti.h"
#include "emsmpc_step_gen.h"

#include <blasfeo_d_aux.h>
#ifdef EMSMPC_ELIMINATE_BLASFEO
#include <blasfeo_d_blasfeo_api.h>
#endif
#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp_sol.h>
#if EMSMPC_QP_HPIPM
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_part_cond.h>
#else
#include <daqp/api.h>
#include <daqp/auxiliary.h>
#include <daqp/daqp.h>
#include <daqp/utils.h>
#include <hpipm_d_cond.h>
#include <hpipm_d_dense_qp.h>
#include <hpipm_d_dense_qp_dim.h>
#include <hpipm_d_dense_qp_sol.h>
#endif

/* LAPACK and BLAS (Fortran interface). BLAS_SYMBOL_PREFIX is the prefix of the library's
 * symbols: empty for the casadi wheel's OpenBLAS or a system LAPACK, scipy_ for the
 * scipy-openblas32 package's OpenBLAS (the build passes it; emsmpc.embedded.c_step). */
#ifndef BLAS_SYMBOL_PREFIX
#define BLAS_SYMBOL_PREFIX
#endif
#define EMSMPC_CAT2(a, b) a##b
#define EMSMPC_CAT(a, b) EMSMPC_CAT2(a, b)
#define EMSMPC_F77(name) EMSMPC_CAT(BLAS_SYMBOL_PREFIX, name)
#define dgetrf_ EMSMPC_F77(dgetrf_)
#define dgetrs_ EMSMPC_F77(dgetrs_)
#define dgemm_ EMSMPC_F77(dgemm_)
#define dpotrf_ EMSMPC_F77(dpotrf_)
#define dtrtri_ EMSMPC_F77(dtrtri_)
#define dtrmm_ EMSMPC_F77(dtrmm_)
#define openblas_set_num_threads EMSMPC_F77(openblas_set_num_threads)
extern void dgetrf_(const int* m, const int* n, double* a, const int* lda, int* ipiv,
                    int* info);
extern void dgetrs_(const char* trans, const int* n, const int* nrhs, const double* a,
                    const int* lda, const int* ipiv, double* b, const int* ldb, int* info);
extern void dgemm_(const char* ta, const char* tb, const int* m, const int* n, const int* k,
                   const double* alpha, const double* a, const int* lda, const double* b,
                   const int* ldb, const double* beta, double* c, const int* ldc);
extern void dpotrf_(const char* uplo, const int* n, double* a, const int* lda, int* info);
extern void dtrtri_(const char* uplo, const char* diag, const int* n, double* a,
                    const int* lda, int* info);
extern void dtrmm_(const char* side, const char* uplo, const char* transa, const char* diag,
                   const int* m, const int* n, const double* alpha, const double* a,
                   const int* lda, double* b, const int* ldb);

#define NS (EMSMPC_NX + EMSMPC_NU)            /* stage state (x_k, v_k) */
#define NXU (EMSMPC_NX + EMSMPC_NU)
#define N_BOUNDS (EMSMPC_NDU + EMSMPC_NA)
#define NZ1 (EMSMPC_NZ > 0 ? EMSMPC_NZ : 1)  /* arrays of zero length are not C */
#define NE (1 + NXU + EMSMPC_NPS)            /* columns of a stage's E and F */
#define N_HPIPM_MEM 12                         /* HPIPM's memory blocks */
#define BIG 1e20                               /* a bound at least this large is none */

struct emsmpc_rti {
  /* the linearisation point, the last solution, and the stage data at the point */
  double w[EMSMPC_NW], w_sol[EMSMPC_NW];
  /* per stage, column-major: E = [x_end, dx_end/d(x, u), dx_end/dp] (nx, NE), Jz =
   * dx_end/dz (nx, nz), Rz = dres/dz (nz, nz), F = [res, dres/d(x, u), dres/dp] (nz, NE)
   * (the dp columns only when EMSMPC_NPS = EMSMPC_NP);
   * after the elimination F holds M = Rz^-1 F and E holds E - Jz M:
   * [c0, A B, S] of dx_{k+1} = A dx + B du + S dp + c0 - x_{k+1} */
  double E[EMSMPC_NX * NE * EMSMPC_N], Jz[EMSMPC_NX * NZ1 * EMSMPC_N];
  double Rz[NZ1 * NZ1 * EMSMPC_N], F[NZ1 * NE * EMSMPC_N];
  int ipiv[NZ1];
#ifdef EMSMPC_ELIMINATE_BLASFEO
  /* one stage's Rz, F, Jz and E in BLASFEO's panel-major form, and their memory */
  struct blasfeo_dmat sRz, sF, sJz, sE;
  void* elim_mem;
#endif
  double grad[EMSMPC_NW], x0_pred[EMSMPC_NX], p_pred[EMSMPC_NP], r_prev[EMSMPC_NU];
  /* HPIPM's stage blocks, column-major */
  double A[NS * NS], B[NS * EMSMPC_NU], b[EMSMPC_N][NS], r0[EMSMPC_NU];
  double q[NS], lbx[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1], ubx[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1];
  double lbu[EMSMPC_NU], ubu[EMSMPC_NU];
#if EMSMPC_QP_HPIPM
  /* the bounds' masks for HPIPM (0: no bound) */
  double lbx_mask[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1], ubx_mask[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1];
  double lbu_mask[EMSMPC_NU], ubu_mask[EMSMPC_NU];
#else
  /* the dense QP from HPIPM: C (m, n) column-major, g, the bounds (H goes straight into
   * the rows below, where its Cholesky factor is formed) */
  double g[EMSMPC_NDU], C[EMSMPC_NA * EMSMPC_NDU];
  double d_lb[EMSMPC_NDU], d_ub[EMSMPC_NDU], d_lg[EMSMPC_NA], d_ug[EMSMPC_NA];
  int idxb[EMSMPC_NDU];
  /* its least-distance form for DAQP, H = R'R (R = L', L from LAPACK's Cholesky):
   * y = R du, rows [R^-1; C R^-1] row-major, linear term R^-T g; bounds [du; C du] */
  double rows[N_BOUNDS * EMSMPC_NDU], v[EMSMPC_NDU], y[EMSMPC_NDU];
  double bupper[N_BOUNDS], blower[N_BOUNDS];
  int sense[N_BOUNDS];
  double du[EMSMPC_NDU], lam[N_BOUNDS];
#endif
  double dx0[EMSMPC_NX], x_in[EMSMPC_NX];
  double r_out[EMSMPC_NU], u_last[EMSMPC_NU], hold_on[EMSMPC_NU], hold_idle[EMSMPC_NU];
  double ds[NS], duk[EMSMPC_NU];
  int prepared, daqp_ready, casadi_ready, iterations, exitflag;
  double phase_s[EMSMPC_N_PHASES];
  /* HPIPM: the stage QP and its solution */
  struct d_ocp_qp_dim dim;
  struct d_ocp_qp qp;
  struct d_ocp_qp_sol sol;
#if EMSMPC_QP_HPIPM
  /* partially condensed onto EMSMPC_N2 blocks, solved by HPIPM's Riccati IPM */
  struct d_ocp_qp_dim dim2;
  struct d_ocp_qp qp2;
  struct d_ocp_qp_sol sol2;
  struct d_part_cond_qp_arg parg;
  struct d_part_cond_qp_ws pws;
  struct d_ocp_qp_ipm_arg iarg;
  struct d_ocp_qp_ipm_ws iws;
  int warm; /* the last solve succeeded: start the next from its solution */
#else
  /* condensed fully, solved by DAQP */
  struct d_dense_qp_dim ddim;
  struct d_dense_qp dqp;
  struct d_dense_qp_sol dsol;
  struct d_cond_qp_arg arg;
  struct d_cond_qp_ws ws;
  DAQPProblem daqp;
  DAQPWorkspace work;
  DAQPResult res;
#endif
  void* hpipm_mem[N_HPIPM_MEM];
  /* CasADi's work vectors, sized for the largest function */
  const casadi_real** argv;
  casadi_real** resv;
  casadi_int* iw;
  casadi_real* wk;
  int mem[3];
};

/* Wall-clock marks of the preparation's phases (EMSMPC_TIMING builds only: a target
 * without clock_gettime compiles without). */
#ifdef EMSMPC_TIMING
static double now_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}
#define MARK(s, i, t0)                    \
  do {                                    \
    double t1_ = now_s();                 \
    (s)->phase_s[i] = t1_ - (t0);         \
    (t0) = t1_;                           \
  } while (0)
#else
static double now_s(void) { return 0.0; }
#define MARK(s, i, t0) ((void)(t0))
#endif

typedef int (*casadi_fn)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);

enum { F_STAGE, F_OUTPUT, F_DRIVE };

static int call(emsmpc_rti* s, int which, casadi_fn fn, const double** in, int n_in,
                double** out, int n_out) {
  int i;
  for (i = 0; i < n_in; ++i) s->argv[i] = in[i];
  for (i = 0; i < n_out; ++i) s->resv[i] = out[i];
  return fn(s->argv, s->resv, s->iw, s->wk, s->mem[which]);
}

static double clip_inf(double v) {
#if EMSMPC_QP_HPIPM
  const double inf = BIG; /* masked where it is reached (set_stages) */
#else
  const double inf = DAQP_INF;
#endif
  if (v > inf) return inf;
  if (v < -inf) return -inf;
  return v;
}

static void* hpipm_alloc(emsmpc_rti* s, int slot, hpipm_size_t size) {
  s->hpipm_mem[slot] = calloc(1, size + 64);
  return s->hpipm_mem[slot];
}

/* ------------------------------------------------------------------ construction */

static int setup_eliminate(emsmpc_rti* s); /* with the elimination, below */

#if EMSMPC_QP_HPIPM
/* HPIPM's settings for the IPM, measured on L5's recorded samples (acados's AVX2
 * BLASFEO): SPEED_ABS with tolerances 1e-8 took 10.7 iterations and gave the first
 * control to 2e-6 of DAQP's; SPEED took 14.2; warm-starting primal and dual from the
 * last solution 8.3; partial condensing onto 8 blocks of N = 25 1.44 ms against 1.82 ms
 * uncondensed and 6.7 ms fully condensed.
 * The tolerance, in L5's closed loop (RTI, 4 s, one run each): 1e-8 8.8 iterations and a
 * feedback of 1.59 ms, 1e-6 6.0 and 0.95 ms, 1e-5 4.8 and 0.88 ms, 1e-4 4.2 and 0.83 ms;
 * the stimulation against 1e-8's at most 1.4e-4, 7.3e-4 and 3.4e-3 of full scale. 1e-6
 * keeps it 50 times below the stimulator's 1 mA step (1/130 of full scale). Another
 * tolerance: -DEMSMPC_IPM_TOL=... in the build's flags. */
#ifndef EMSMPC_IPM_TOL
#define EMSMPC_IPM_TOL 1e-6
#endif
#define IPM_TOL EMSMPC_IPM_TOL
#define IPM_ITER_MAX 50
/* The soft activation bounds' quadratic penalty on their slacks (as the Python route's
 * DAQP soft rows: 1/rho_soft, rho_soft = 1e-6). */
#define SOFT_PENALTY 1e6

static int setup_ipm(emsmpc_rti* s) {
  int bs[EMSMPC_N + 1], iter_max = IPM_ITER_MAX, warm = 2;
  double tol = IPM_TOL;
  void* m;
  d_part_cond_qp_compute_block_size(EMSMPC_N, EMSMPC_N2, bs);
  if (!(m = hpipm_alloc(s, 3, d_ocp_qp_dim_memsize(EMSMPC_N2)))) return 1;
  d_ocp_qp_dim_create(EMSMPC_N2, &s->dim2, m);
  d_part_cond_qp_compute_dim(&s->dim, bs, &s->dim2);
  if (!(m = hpipm_alloc(s, 4, d_part_cond_qp_arg_memsize(EMSMPC_N2)))) return 1;
  d_part_cond_qp_arg_create(EMSMPC_N2, &s->parg, m);
  d_part_cond_qp_arg_set_default(&s->parg);
  if (!(m = hpipm_alloc(s, 5, d_part_cond_qp_ws_memsize(&s->dim, bs, &s->dim2, &s->parg))))
    return 1;
  d_part_cond_qp_ws_create(&s->dim, bs, &s->dim2, &s->parg, &s->pws, m);
  if (!(m = hpipm_alloc(s, 6, d_ocp_qp_memsize(&s->dim2)))) return 1;
  d_ocp_qp_create(&s->dim2, &s->qp2, m);
  if (!(m = hpipm_alloc(s, 7, d_ocp_qp_sol_memsize(&s->dim2)))) return 1;
  d_ocp_qp_sol_create(&s->dim2, &s->sol2, m);
  if (!(m = hpipm_alloc(s, 8, d_ocp_qp_ipm_arg_memsize(&s->dim2)))) return 1;
  d_ocp_qp_ipm_arg_create(&s->dim2, &s->iarg, m);
  d_ocp_qp_ipm_arg_set_default(SPEED_ABS, &s->iarg);
  d_ocp_qp_ipm_arg_set_tol_stat(&tol, &s->iarg);
  d_ocp_qp_ipm_arg_set_tol_eq(&tol, &s->iarg);
  d_ocp_qp_ipm_arg_set_tol_ineq(&tol, &s->iarg);
  d_ocp_qp_ipm_arg_set_tol_comp(&tol, &s->iarg);
  d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &s->iarg);
  d_ocp_qp_ipm_arg_set_warm_start(&warm, &s->iarg);
  if (!(m = hpipm_alloc(s, 9, d_ocp_qp_ipm_ws_memsize(&s->dim2, &s->iarg)))) return 1;
  d_ocp_qp_ipm_ws_create(&s->dim2, &s->iarg, &s->iws, m);
  return 0;
}

/* Stage k's bounded states soft (the activations; for the SQP also the range of motion,
 * as the Python QP's soft rows): slack i on box bound nbu + i (HPIPM orders a stage's box
 * bounds u first, then x), quadratic penalty, slacks >= 0. */
static void soft_bounds(emsmpc_rti* s, int k, int nbu) {
  int i, idxs[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1];
  double Z[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1], zero[EMSMPC_NBX > 0 ? EMSMPC_NBX : 1];
  for (i = 0; i < EMSMPC_NBX; ++i) {
    idxs[i] = nbu + i;
    Z[i] = SOFT_PENALTY;
    zero[i] = 0.0;
  }
  d_ocp_qp_set_idxs(k, idxs, &s->qp);
  d_ocp_qp_set_Zl(k, Z, &s->qp);
  d_ocp_qp_set_Zu(k, Z, &s->qp);
  d_ocp_qp_set_zl(k, zero, &s->qp);
  d_ocp_qp_set_zu(k, zero, &s->qp);
  d_ocp_qp_set_lls(k, zero, &s->qp);
  d_ocp_qp_set_lus(k, zero, &s->qp);
}
#endif

static int setup_hpipm(emsmpc_rti* s) {
  int nx[EMSMPC_N + 1], nu[EMSMPC_N + 1], nbx[EMSMPC_N + 1], nbu[EMSMPC_N + 1];
  int ng[EMSMPC_N + 1], nsl[EMSMPC_N + 1], idxbu[EMSMPC_NU], idxbx[EMSMPC_NBX + 1];
  int k, i;
  void* m;
  for (k = 0; k <= EMSMPC_N; ++k) {
    nx[k] = k == 0 ? 0 : NS; /* s_0 is the estimate: not a variable */
    nu[k] = k < EMSMPC_N ? EMSMPC_NU : 0;
    nbu[k] = nu[k];
    nbx[k] = k == 0 ? 0 : EMSMPC_NBX;
    ng[k] = 0;
    /* The activation bounds are soft (a linearised activation can cross 0 where the
     * nonlinear one cannot): slacks in HPIPM's IPM, DAQP's soft rows otherwise. */
    nsl[k] = EMSMPC_QP_HPIPM ? nbx[k] : 0;
  }
  if (!(m = hpipm_alloc(s, 0, d_ocp_qp_dim_memsize(EMSMPC_N)))) return 1;
  d_ocp_qp_dim_create(EMSMPC_N, &s->dim, m);
#ifdef EMSMPC_HPIPM_SPLIT_SLACKS
  /* HPIPM releases after the casadi wheel's split the slack counts (nsbx, nsbu, nsg). */
  {
    int none[EMSMPC_N + 1] = {0};
    d_ocp_qp_dim_set_all(nx, nu, nbx, nbu, ng, nsl, none, none, &s->dim);
  }
#else
  d_ocp_qp_dim_set_all(nx, nu, nbx, nbu, ng, nsl, &s->dim);
#endif
  if (!(m = hpipm_alloc(s, 1, d_ocp_qp_memsize(&s->dim)))) return 1;
  d_ocp_qp_create(&s->dim, &s->qp, m);
  if (!(m = hpipm_alloc(s, 2, d_ocp_qp_sol_memsize(&s->dim)))) return 1;
  d_ocp_qp_sol_create(&s->dim, &s->sol, m);
#if EMSMPC_QP_HPIPM
  if (setup_ipm(s)) return 1;
#else
  if (!(m = hpipm_alloc(s, 3, d_dense_qp_dim_memsize()))) return 1;
  d_dense_qp_dim_create(&s->ddim, m);
  d_cond_qp_compute_dim(&s->dim, &s->ddim);
  if (s->ddim.nv != EMSMPC_NDU || s->ddim.nb != EMSMPC_NDU || s->ddim.ng != EMSMPC_NA ||
      s->ddim.ne != 0)
    return 1;
  if (!(m = hpipm_alloc(s, 4, d_dense_qp_memsize(&s->ddim)))) return 1;
  d_dense_qp_create(&s->ddim, &s->dqp, m);
  if (!(m = hpipm_alloc(s, 5, d_dense_qp_sol_memsize(&s->ddim)))) return 1;
  d_dense_qp_sol_create(&s->ddim, &s->dsol, m);
  if (!(m = hpipm_alloc(s, 6, d_cond_qp_arg_memsize()))) return 1;
  d_cond_qp_arg_create(&s->arg, m);
  d_cond_qp_arg_set_default(&s->arg);
  d_cond_qp_arg_set_comp_prim_sol(1, &s->arg);
  d_cond_qp_arg_set_comp_dual_sol_eq(0, &s->arg);
  d_cond_qp_arg_set_comp_dual_sol_ineq(0, &s->arg);
  if (!(m = hpipm_alloc(s, 7, d_cond_qp_ws_memsize(&s->dim, &s->arg)))) return 1;
  d_cond_qp_ws_create(&s->dim, &s->arg, &s->ws, m);
#endif
  /* The constants: the cost's Hessian blocks and which bounds there are. */
  for (i = 0; i < EMSMPC_NU; ++i) idxbu[i] = i;
  for (i = 0; i < EMSMPC_NBX; ++i) idxbx[i] = emsmpc_x_bounded[i];
  for (k = 0; k <= EMSMPC_N; ++k) {
    if (k < EMSMPC_N) {
      d_ocp_qp_set_R(k, (double*)(emsmpc_R + k * EMSMPC_NU * EMSMPC_NU), &s->qp);
      d_ocp_qp_set_idxbu(k, idxbu, &s->qp);
    }
    if (k > 0) {
      d_ocp_qp_set_Q(k, (double*)(emsmpc_Q + k * NS * NS), &s->qp);
      if (k < EMSMPC_N) d_ocp_qp_set_S(k, (double*)(emsmpc_S + k * EMSMPC_NU * NS), &s->qp);
      if (EMSMPC_NBX > 0) d_ocp_qp_set_idxbx(k, idxbx, &s->qp);
#if EMSMPC_QP_HPIPM
      if (EMSMPC_NBX > 0) soft_bounds(s, k, nbu[k]);
#endif
    }
  }
  return 0;
}

#if defined(__GNUC__)
/* OpenBLAS's thread count, when the LAPACK linked is OpenBLAS (a weak symbol: NULL with
 * any other). */
extern void openblas_set_num_threads(int) __attribute__((weak));
#endif

emsmpc_rti* emsmpc_rti_create(const double* w_init, const double* u_last) {
  casadi_int a, r, i_w, r_w, max_a = 0, max_r = 0, max_iw = 0, max_w = 0;
  int k;
  int (*work_fns[3])(casadi_int*, casadi_int*, casadi_int*, casadi_int*) = {
      emsmpc_stage_data_work, emsmpc_output_work, emsmpc_drive_work};
  emsmpc_rti* s = (emsmpc_rti*)calloc(1, sizeof(emsmpc_rti));
  if (!s) return NULL;
#if defined(__GNUC__)
  /* One thread: the factorisations are a few hundred rows, where threads cost more than
   * they give, and a real-time loop must not wake the other core. */
  if (openblas_set_num_threads) openblas_set_num_threads(1);
#endif
  for (k = 0; k < 3; ++k) {
    work_fns[k](&a, &r, &i_w, &r_w);
    if (a > max_a) max_a = a;
    if (r > max_r) max_r = r;
    if (i_w > max_iw) max_iw = i_w;
    if (r_w > max_w) max_w = r_w;
  }
  s->argv = (const casadi_real**)calloc(max_a + 1, sizeof(casadi_real*));
  s->resv = (casadi_real**)calloc(max_r + 1, sizeof(casadi_real*));
  s->iw = (casadi_int*)calloc(max_iw + 1, sizeof(casadi_int));
  s->wk = (casadi_real*)calloc(max_w + 1, sizeof(casadi_real));
  if (!s->argv || !s->resv || !s->iw || !s->wk || setup_hpipm(s) || setup_eliminate(s)) {
    emsmpc_rti_free(s);
    return NULL;
  }
  emsmpc_stage_data_incref();
  emsmpc_output_incref();
  emsmpc_drive_incref();
  s->mem[F_STAGE] = emsmpc_stage_data_checkout();
  s->mem[F_OUTPUT] = emsmpc_output_checkout();
  s->mem[F_DRIVE] = emsmpc_drive_checkout();
  s->casadi_ready = 1;
  memcpy(s->w_sol, w_init, sizeof(s->w_sol));
  for (k = 0; k < EMSMPC_NU; ++k) s->u_last[k] = u_last ? u_last[k] : 0.0;
#if !EMSMPC_QP_HPIPM
  /* The controls' bounds are hard, the activation rows soft (a linearised activation
   * can cross 0 where the nonlinear one cannot). */
  for (k = 0; k < N_BOUNDS; ++k) s->sense[k] = k < EMSMPC_NDU ? 0 : SOFT;
  /* The least-distance problem: no Hessian (the identity), every bound a row. */
  s->daqp.n = EMSMPC_NDU;
  s->daqp.m = N_BOUNDS;
  s->daqp.ms = 0;
  s->daqp.H = NULL;
  s->daqp.f = s->v;
  s->daqp.A = s->rows;
  s->daqp.bupper = s->bupper;
  s->daqp.blower = s->blower;
  s->daqp.sense = s->sense;
  s->res.x = s->y;
  s->res.lam = s->lam;
#endif
  return s;
}

void emsmpc_rti_free(emsmpc_rti* s) {
  int i;
  if (!s) return;
#if !EMSMPC_QP_HPIPM
  if (s->daqp_ready) {
    free_daqp_workspace(&s->work);
    free_daqp_ldp(&s->work);
  }
#endif
  if (s->casadi_ready) {
    emsmpc_stage_data_release(s->mem[F_STAGE]);
    emsmpc_output_release(s->mem[F_OUTPUT]);
    emsmpc_drive_release(s->mem[F_DRIVE]);
    emsmpc_stage_data_decref();
    emsmpc_output_decref();
    emsmpc_drive_decref();
  }
  for (i = 0; i < N_HPIPM_MEM; ++i) free(s->hpipm_mem[i]);
#ifdef EMSMPC_ELIMINATE_BLASFEO
  free(s->elim_mem);
#endif
  free(s->argv);
  free(s->resv);
  free(s->iw);
  free(s->wk);
  free(s);
}

/* ------------------------------------------------------------------ the stage QP */

/* The collocation states eliminated stage by stage: M = Rz^-1 F (LU), E -= Jz M.
 * Returns 1 when an Rz is singular.
 * By BLASFEO where it is built for the processor (EMSMPC_ELIMINATE_BLASFEO, set by the
 * build): on L5's 25 blocks of 40 with 31 right-hand sides, acados's AVX2 BLASFEO took
 * 0.23 ms with the packing, scipy-openblas32's LAPACK 0.46 ms and the casadi wheel's
 * generic BLASFEO 0.86 ms (best of 200, one run); by LAPACK otherwise. */
#ifdef EMSMPC_ELIMINATE_BLASFEO
static int setup_eliminate(emsmpc_rti* s) {
  const int rows[4] = {NZ1, NZ1, EMSMPC_NX, EMSMPC_NX}, cols[4] = {NZ1, NE, NZ1, NE};
  struct blasfeo_dmat* mats[4] = {&s->sRz, &s->sF, &s->sJz, &s->sE};
  hpipm_size_t size[4], total = 64;
  char* m;
  int i;
  for (i = 0; i < 4; ++i) {
    size[i] = (blasfeo_memsize_dmat(rows[i], cols[i]) + 63) / 64 * 64;
    total += size[i];
  }
  s->elim_mem = calloc(1, total);
  if (!s->elim_mem) return 1;
  m = (char*)(((size_t)s->elim_mem + 63) / 64 * 64); /* BLASFEO wants 64-byte alignment */
  for (i = 0; i < 4; ++i) {
    blasfeo_create_dmat(rows[i], cols[i], mats[i], m);
    m += size[i];
  }
  return 0;
}

static int eliminate(emsmpc_rti* s) {
  int k, i;
  const int nx = EMSMPC_NX, nz = EMSMPC_NZ, ne = NE;
  if (nz == 0) return 0;
  for (k = 0; k < EMSMPC_N; ++k) {
    double* Fk = s->F + k * ne * nz;
    double* Ek = s->E + k * nx * ne;
    blasfeo_pack_dmat(nz, nz, s->Rz + k * nz * nz, nz, &s->sRz, 0, 0);
    blasfeo_pack_dmat(nz, ne, Fk, nz, &s->sF, 0, 0);
    blasfeo_pack_dmat(nx, nz, s->Jz + k * nx * nz, nx, &s->sJz, 0, 0);
    blasfeo_pack_dmat(nx, ne, Ek, nx, &s->sE, 0, 0);
    blasfeo_dgetrf_rp(nz, nz, &s->sRz, 0, 0, &s->sRz, 0, 0, s->ipiv);
    for (i = 0; i < nz; ++i) { /* LAPACK's info > 0: a zero pivot */
      double d = blasfeo_dgeex1(&s->sRz, i, i);
      if (d == 0.0 || !isfinite(d)) return 1;
    }
    blasfeo_drowpe(nz, s->ipiv, &s->sF);
    blasfeo_dtrsm_llnu(nz, ne, 1.0, &s->sRz, 0, 0, &s->sF, 0, 0, &s->sF, 0, 0);
    blasfeo_dtrsm_lunn(nz, ne, 1.0, &s->sRz, 0, 0, &s->sF, 0, 0, &s->sF, 0, 0);
    blasfeo_dgemm_nn(nx, ne, nz, -1.0, &s->sJz, 0, 0, &s->sF, 0, 0, 1.0, &s->sE, 0, 0, &s->sE,
                     0, 0);
    blasfeo_unpack_dmat(nz, ne, &s->sF, 0, 0, Fk, nz);
    blasfeo_unpack_dmat(nx, ne, &s->sE, 0, 0, Ek, nx);
  }
  return 0;
}
#else
static int setup_eliminate(emsmpc_rti* s) {
  (void)s;
  return 0;
}

static int eliminate(emsmpc_rti* s) {
  int k, info = 0;
  const int nx = EMSMPC_NX, nz = EMSMPC_NZ, ne = NE;
  const double one = 1.0, minus = -1.0;
  if (nz == 0) return 0;
  for (k = 0; k < EMSMPC_N; ++k) {
    double* Rk = s->Rz + k * nz * nz;
    double* Fk = s->F + k * ne * nz;
    dgetrf_(&nz, &nz, Rk, &nz, s->ipiv, &info);
    if (info != 0) return 1;
    dgetrs_("N", &nz, &ne, Rk, &nz, s->ipiv, Fk, &nz, &info);
    if (info != 0) return 1;
    dgemm_("N", "N", &nx, &ne, &nz, &minus, s->Jz + k * nx * nz, &nx, Fk, &nz, &one,
           s->E + k * nx * ne, &nx);
  }
  return 0;
}
#endif

/* b_k of every stage for the estimate's deviation dx0 (nx) and the disturbance's dp:
 * b_0 = (A_0 dx0 + S_0 dp + c_0, u_0 - v_1), b_k = (S_k dp + c_k, u_k - v_{k+1}). */
static void set_rhs(emsmpc_rti* s, const double* dx0, const double* dp) {
  int k, i, j;
  for (k = 0; k < EMSMPC_N; ++k) {
    double* b = s->b[k];
    const double* Ek = s->E + k * NE * EMSMPC_NX;
    const double* Sk = Ek + (1 + NXU) * EMSMPC_NX;
    for (i = 0; i < EMSMPC_NX; ++i)
      b[i] = Ek[i] - s->w[emsmpc_x_idx[(k + 1) * EMSMPC_NX + i]];
    for (j = 0; j < EMSMPC_NPS; ++j) /* none without sensitivities: dp is then 0 */
      if (dp[j] != 0.0)
        for (i = 0; i < EMSMPC_NX; ++i) b[i] += Sk[j * EMSMPC_NX + i] * dp[j];
    if (k == 0) {
      for (j = 0; j < EMSMPC_NX; ++j)
        if (dx0[j] != 0.0)
          for (i = 0; i < EMSMPC_NX; ++i) b[i] += Ek[(1 + j) * EMSMPC_NX + i] * dx0[j];
    }
    for (i = 0; i < EMSMPC_NU; ++i)
      b[EMSMPC_NX + i] = s->w[emsmpc_u_idx[k * EMSMPC_NU + i]] -
                         s->w[emsmpc_v_idx[(k + 1) * EMSMPC_NU + i]];
    d_ocp_qp_set_b(k, b, &s->qp);
  }
  /* r_0 = grad_u0 + S_0 ds_0, ds_0 = (dx0, r_prev - v_0): the cost's coupling of u_0
   * with the fixed s_0. */
  for (i = 0; i < EMSMPC_NU; ++i) s->r0[i] = s->grad[emsmpc_u_idx[i]];
  for (j = 0; j < NS; ++j) {
    double d = j < EMSMPC_NX ? dx0[j]
                             : s->r_prev[j - EMSMPC_NX] - s->w[emsmpc_v_idx[j - EMSMPC_NX]];
    if (d != 0.0)
      for (i = 0; i < EMSMPC_NU; ++i) s->r0[i] += emsmpc_S[j * EMSMPC_NU + i] * d;
  }
  d_ocp_qp_set_r(0, s->r0, &s->qp);
}

/* The matrices, gradient and bounds of every stage at the linearisation point. */
static void set_stages(emsmpc_rti* s) {
  int k, i, j;
  for (k = 0; k < EMSMPC_N; ++k) {
    const double* ABk = s->E + k * NE * EMSMPC_NX + EMSMPC_NX; /* after column 0 */
    memset(s->A, 0, sizeof(s->A));
    memset(s->B, 0, sizeof(s->B));
    for (j = 0; j < EMSMPC_NX; ++j)
      for (i = 0; i < EMSMPC_NX; ++i) s->A[j * NS + i] = ABk[j * EMSMPC_NX + i];
    for (j = 0; j < EMSMPC_NU; ++j) {
      for (i = 0; i < EMSMPC_NX; ++i) s->B[j * NS + i] = ABk[(EMSMPC_NX + j) * EMSMPC_NX + i];
      s->B[j * NS + EMSMPC_NX + j] = 1.0; /* v_{k+1} = u_k */
    }
    if (k > 0) d_ocp_qp_set_A(k, s->A, &s->qp);
    d_ocp_qp_set_B(k, s->B, &s->qp);
    for (i = 0; i < EMSMPC_NU; ++i) {
      int iu = emsmpc_u_idx[k * EMSMPC_NU + i];
      s->duk[i] = s->grad[iu];
      s->lbu[i] = clip_inf(emsmpc_lbw[iu] - s->w[iu]);
      s->ubu[i] = clip_inf(emsmpc_ubw[iu] - s->w[iu]);
    }
    if (k > 0) d_ocp_qp_set_r(k, s->duk, &s->qp);
    d_ocp_qp_set_lbu(k, s->lbu, &s->qp);
    d_ocp_qp_set_ubu(k, s->ubu, &s->qp);
#if EMSMPC_QP_HPIPM
    for (i = 0; i < EMSMPC_NU; ++i) {
      s->lbu_mask[i] = s->lbu[i] > -BIG;
      s->ubu_mask[i] = s->ubu[i] < BIG;
    }
    d_ocp_qp_set_lbu_mask(k, s->lbu_mask, &s->qp);
    d_ocp_qp_set_ubu_mask(k, s->ubu_mask, &s->qp);
#endif
  }
  for (k = 1; k <= EMSMPC_N; ++k) {
    for (i = 0; i < EMSMPC_NX; ++i) s->q[i] = s->grad[emsmpc_x_idx[k * EMSMPC_NX + i]];
    for (i = 0; i < EMSMPC_NU; ++i)
      s->q[EMSMPC_NX + i] = s->grad[emsmpc_v_idx[k * EMSMPC_NU + i]];
    d_ocp_qp_set_q(k, s->q, &s->qp);
    for (i = 0; i < EMSMPC_NBX; ++i) {
      int ix = emsmpc_x_idx[k * EMSMPC_NX + emsmpc_x_bounded[i]];
      s->lbx[i] = clip_inf(emsmpc_lbw[ix] - s->w[ix]);
      s->ubx[i] = clip_inf(emsmpc_ubw[ix] - s->w[ix]);
    }
    if (EMSMPC_NBX > 0) {
      d_ocp_qp_set_lbx(k, s->lbx, &s->qp);
      d_ocp_qp_set_ubx(k, s->ubx, &s->qp);
#if EMSMPC_QP_HPIPM
      for (i = 0; i < EMSMPC_NBX; ++i) {
        s->lbx_mask[i] = s->lbx[i] > -BIG;
        s->ubx_mask[i] = s->ubx[i] < BIG;
      }
      d_ocp_qp_set_lbx_mask(k, s->lbx_mask, &s->qp);
      d_ocp_qp_set_ubx_mask(k, s->ubx_mask, &s->qp);
#endif
    }
  }
}

#if !EMSMPC_QP_HPIPM
/* The dense QP's vectors into DAQP's: v = R^-T g (R^-1 upper, the rows' first n), the
 * bounds of du (HPIPM: box bound i is on variable idxb[i]) and of C du. */
static void dense_vectors(emsmpc_rti* s) {
  int i, j;
  const int n = EMSMPC_NDU;
  d_dense_qp_get_g(&s->dqp, s->g);
  d_dense_qp_get_lb(&s->dqp, s->d_lb);
  d_dense_qp_get_ub(&s->dqp, s->d_ub);
  d_dense_qp_get_lg(&s->dqp, s->d_lg);
  d_dense_qp_get_ug(&s->dqp, s->d_ug);
  for (j = 0; j < n; ++j) {
    double acc = 0.0;
    for (i = 0; i <= j; ++i) acc += s->rows[i * n + j] * s->g[i];
    s->v[j] = acc;
  }
  for (i = 0; i < n; ++i) {
    s->blower[s->idxb[i]] = clip_inf(s->d_lb[i]);
    s->bupper[s->idxb[i]] = clip_inf(s->d_ub[i]);
  }
  for (i = 0; i < EMSMPC_NA; ++i) {
    s->blower[n + i] = clip_inf(s->d_lg[i]);
    s->bupper[n + i] = clip_inf(s->d_ug[i]);
  }
}

/* The dense QP's matrices into the least-distance rows: H = L L' (Cholesky), R = L', so
 * R^-1 row-major is L^-1 column-major (dtrtri) and C R^-1 = C L^-T (dtrmm). Returns 0,
 * or 1 when H is not positive definite (or not finite). */
static int dense_matrices(emsmpc_rti* s) {
  int i, j, info = 0;
  const int n = EMSMPC_NDU, m = EMSMPC_NA;
  const double one = 1.0;
  d_dense_qp_get_H(&s->dqp, s->rows); /* its lower triangle is what the Cholesky reads */
  d_dense_qp_get_C(&s->dqp, s->C);
  d_dense_qp_get_idxb(&s->dqp, s->idxb);
  dpotrf_("L", &n, s->rows, &n, &info);
  if (info != 0) return 1;
  dtrtri_("L", "N", &n, s->rows, &n, &info);
  if (info != 0) return 1;
  for (j = 0; j < n; ++j) { /* column j of L^-1: zero above the diagonal */
    for (i = 0; i < j; ++i) s->rows[j * n + i] = 0.0;
    if (!isfinite(s->rows[j * n + j])) return 1;
  }
  if (m > 0) {
    dtrmm_("R", "L", "T", "N", &m, &n, &one, s->rows, &n, s->C, &m);
    for (i = 0; i < m; ++i) /* row-major, after R^-1's n rows */
      for (j = 0; j < n; ++j) s->rows[(n + i) * n + j] = s->C[j * m + i];
  }
  return 0;
}

/* du = R^-1 y from DAQP's least-distance solution y. */
static void primal(emsmpc_rti* s) {
  int i, j;
  const int n = EMSMPC_NDU;
  for (i = 0; i < n; ++i) {
    double acc = 0.0;
    for (j = i; j < n; ++j) acc += s->rows[i * n + j] * s->y[j];
    s->du[i] = acc;
  }
}
#endif

/* The last feedback's solution (HPIPM expanded it onto the stages) onto the whole
 * decision vector: w_sol = w + dw, the collocation states from Mz. */
static void expand(emsmpc_rti* s) {
  int k, i, j;
  memcpy(s->w_sol, s->w, sizeof(s->w_sol));
  for (i = 0; i < EMSMPC_NX; ++i) s->w_sol[emsmpc_x_idx[i]] = s->x_in[i];
  for (i = 0; i < EMSMPC_NU; ++i) s->w_sol[emsmpc_v_idx[i]] = s->r_prev[i];
  for (k = 0; k < EMSMPC_N; ++k) {
    double dxu[NXU];
    d_ocp_qp_sol_get_u(k, &s->sol, s->duk);
    if (k == 0) {
      for (i = 0; i < EMSMPC_NX; ++i) dxu[i] = s->dx0[i];
    } else {
      d_ocp_qp_sol_get_x(k, &s->sol, s->ds);
      for (i = 0; i < EMSMPC_NX; ++i) dxu[i] = s->ds[i];
    }
    for (i = 0; i < EMSMPC_NU; ++i) {
      dxu[EMSMPC_NX + i] = s->duk[i];
      s->w_sol[emsmpc_u_idx[k * EMSMPC_NU + i]] += s->duk[i];
    }
    for (i = 0; i < EMSMPC_NZ; ++i) {
      const double* M = s->F + k * NE * NZ1;
      double dz = -M[i];
      for (j = 0; j < NXU; ++j) dz -= M[(1 + j) * NZ1 + i] * dxu[j];
      s->w_sol[emsmpc_z_idx[k * NZ1 + i]] += dz;
    }
  }
  for (k = 1; k <= EMSMPC_N; ++k) {
    d_ocp_qp_sol_get_x(k, &s->sol, s->ds);
    for (i = 0; i < EMSMPC_NX; ++i) s->w_sol[emsmpc_x_idx[k * EMSMPC_NX + i]] += s->ds[i];
    for (i = 0; i < EMSMPC_NU; ++i)
      s->w_sol[emsmpc_v_idx[k * EMSMPC_NU + i]] += s->ds[EMSMPC_NX + i];
  }
}

/* ------------------------------------------------------------------ the two phases */

/* The preparation at s->w_sol (shifted and clipped when shift is 1) with the previous
 * control s->r_prev. */
static int prepare(emsmpc_rti* s, const double* q_ref, const double* qd_ref,
                   const double* p, double shift, double t0) {
  int flag;
  static const double zero[EMSMPC_NX + EMSMPC_NP] = {0};
  {
    const double* in[6] = {s->w_sol, q_ref, qd_ref, s->r_prev, p, &shift};
    double* out[6] = {s->w, s->E, s->Jz, s->Rz, s->F, s->grad};
    if (call(s, F_STAGE, emsmpc_stage_data, in, 6, out, 6)) return EMSMPC_ERROR;
  }
  MARK(s, 0, t0);
  if (eliminate(s)) return EMSMPC_ERROR; /* a singular collocation block */
  for (flag = 0; flag < EMSMPC_NX; ++flag) s->x0_pred[flag] = s->w[emsmpc_x_idx[flag]];
  memcpy(s->p_pred, p, sizeof(s->p_pred));
  set_stages(s);
#if EMSMPC_QP_HPIPM
  (void)zero;
  MARK(s, 1, t0);
  /* The partially condensed QP's matrices; its vectors follow in the feedback. */
  d_part_cond_qp_cond_lhs(&s->qp, &s->qp2, &s->parg, &s->pws);
  MARK(s, 2, t0);
  s->phase_s[3] = s->phase_s[4] = s->phase_s[5] = 0.0;
#else
  set_rhs(s, zero, zero); /* at the predicted state: dx0 = 0, dp = 0 */
  MARK(s, 1, t0);
  d_cond_qp_cond(&s->qp, &s->dqp, &s->arg, &s->ws);
  MARK(s, 2, t0);
  if (dense_matrices(s)) return EMSMPC_ERROR; /* a Hessian not positive definite */
  dense_vectors(s);
  MARK(s, 3, t0);
  if (!s->daqp_ready) {
    /* Once: DAQP allocates its workspace and forms the least-distance problem. */
    memset(&s->work, 0, sizeof(s->work));
    flag = setup_daqp(&s->daqp, &s->work, NULL);
    if (flag < 0) return EMSMPC_ERROR;
    s->work.settings->iter_limit = 2000; /* a cold start on L5 took up to 120 */
    s->work.settings->eps_prox = 0.0;    /* a least-distance problem: no proximal term */
    /* As the Python route's DAQP (ocp/qp/daqp_solver.py): the soft rows' penalty 1/rho
     * = 1e6 (this older DAQP's default rho is 1e-3: its L5 steps violated an activation
     * bound by 1e-4) and its pivot tolerance. */
    s->work.settings->rho_soft = 1e-6;
    s->work.settings->pivot_tol = 1e-8;
    s->daqp_ready = 1;
  } else {
    /* New rows: renormalise them in place, then re-add the last active set (its
     * factorisation belonged to the old rows). */
    flag = update_ldp(UPDATE_M + UPDATE_v + UPDATE_d, &s->work);
    if (flag < 0) return EMSMPC_ERROR;
    reset_daqp_workspace(&s->work);
    activate_constraints(&s->work);
  }
  MARK(s, 4, t0);
  /* Solved at the predicted state: the feedback starts from this active set. */
  daqp_solve(&s->res, &s->work);
  MARK(s, 5, t0);
#endif
  s->prepared = 1;
  return EMSMPC_OK;
}

int emsmpc_rti_prepare(emsmpc_rti* s, const double* q_ref, const double* qd_ref,
                       const double* p) {
  double t0 = now_s();
  s->prepared = 0;
  {
    const double* in[1] = {s->u_last};
    double* out[1] = {s->r_prev};
    if (call(s, F_DRIVE, emsmpc_drive, in, 1, out, 1)) return EMSMPC_ERROR;
  }
  return prepare(s, q_ref, qd_ref, p, 1.0, t0);
}

int emsmpc_rti_prepare_at(emsmpc_rti* s, const double* w, const double* r_prev,
                          const double* q_ref, const double* qd_ref, const double* p) {
  double t0 = now_s();
  s->prepared = 0;
  memcpy(s->w_sol, w, sizeof(s->w_sol));
  memcpy(s->r_prev, r_prev, sizeof(s->r_prev));
  return prepare(s, q_ref, qd_ref, p, 0.0, t0);
}

/* The safety layer's ramp to zero from the last output: max(u_last - ramp, 0), within
 * [0, u_cap] (a decrease passes the rate limit). */
static void ramp_down(emsmpc_rti* s, double* u) {
  int k;
  for (k = 0; k < EMSMPC_NU; ++k) {
    double v = s->u_last[k] - EMSMPC_RAMP_RATE;
    v = v > 1e-9 ? v : 0.0;
    u[k] = v > emsmpc_u_cap[k] ? emsmpc_u_cap[k] : v;
  }
}

/* The feedback's QP after set_rhs: solved and expanded onto the stages (s->sol);
 * returns 1 when solved. Records the iterations and the solver's exit flag. */
#if EMSMPC_QP_HPIPM
static int solve(emsmpc_rti* s) {
  int k, status, iter, ok, warm;
  d_part_cond_qp_cond_rhs(&s->qp, &s->qp2, &s->parg, &s->pws);
  /* From the last solution where it succeeded (primal and dual), else from HPIPM's own
   * initial point: a failed solve's iterate is no start. */
  warm = s->warm ? 2 : 0;
  d_ocp_qp_ipm_arg_set_warm_start(&warm, &s->iarg);
  d_ocp_qp_ipm_solve(&s->qp2, &s->sol2, &s->iarg, &s->iws);
  d_ocp_qp_ipm_get_status(&s->iws, &status);
  d_ocp_qp_ipm_get_iter(&s->iws, &iter);
  s->iterations = iter;
  s->exitflag = status;
  ok = status == SUCCESS;
  if (ok) {
#ifdef EMSMPC_HPIPM_EXPAND_WITH_QP
    d_part_cond_qp_expand_sol(&s->qp, &s->qp2, &s->sol2, &s->sol, &s->parg, &s->pws);
#else
    d_part_cond_qp_expand_sol(&s->qp, &s->sol2, &s->sol, &s->parg, &s->pws);
#endif
    d_ocp_qp_sol_get_u(0, &s->sol, s->duk);
    for (k = 0; k < EMSMPC_NU; ++k) ok = ok && isfinite(s->duk[k]);
  }
  s->warm = ok;
  return ok;
}
#else
static int solve(emsmpc_rti* s) {
  int k;
  d_cond_qp_cond_rhs(&s->qp, &s->dqp, &s->arg, &s->ws);
  dense_vectors(s);
  if (update_ldp(UPDATE_v + UPDATE_d, &s->work) < 0) {
    s->res.exitflag = EXIT_INFEASIBLE; /* bounds crossed: not solved */
    s->res.iter = 0;
  } else {
    s->work.reuse_ind = 0; /* the right-hand side changed */
    daqp_solve(&s->res, &s->work);
  }
  s->iterations = s->res.iter;
  s->exitflag = s->res.exitflag;
  if (s->res.exitflag > 0) primal(s);
  for (k = 0; k < EMSMPC_NDU && s->res.exitflag > 0; ++k)
    if (!isfinite(s->du[k])) s->res.exitflag = -100;
  if (s->res.exitflag <= 0) return 0;
  /* onto the stages (HPIPM's variable order) */
  blasfeo_pack_dvec(EMSMPC_NDU, s->du, 1, s->dsol.v, 0); /* in every HPIPM */
  d_cond_qp_expand_sol(&s->qp, &s->dsol, &s->sol, &s->arg, &s->ws);
  return 1;
}
#endif

int emsmpc_rti_feedback(emsmpc_rti* s, const double* x_hat, const double* p_hat, double* u) {
  int k, ok, status = EMSMPC_OK, finite = 1;
  double dp[EMSMPC_NP];
  for (k = 0; k < EMSMPC_NX; ++k) finite = finite && isfinite(x_hat[k]);
  for (k = 0; k < EMSMPC_NP; ++k) finite = finite && isfinite(p_hat[k]);
  if (!finite) {
    /* A NaN would be clipped into the bounds and planned on: refuse it. */
    s->prepared = 0;
    ramp_down(s, u);
    status = EMSMPC_FALLBACK_BAD_ESTIMATE;
  } else if (EMSMPC_NPS == 0 && s->prepared &&
             memcmp(p_hat, s->p_pred, sizeof(s->p_pred)) != 0) {
    /* Built without parameter sensitivities (the SQP's step): a p_hat that is not the
     * preparation's cannot be planned on. */
    s->prepared = 0;
    ramp_down(s, u);
    status = EMSMPC_FALLBACK_NEW_PARAMETERS;
  } else if (!s->prepared) {
    ramp_down(s, u);
    status = EMSMPC_FALLBACK_NOT_PREPARED;
  } else {
    s->prepared = 0;
    /* The estimate clipped into the states' bounds, as the Python controller does. */
    for (k = 0; k < EMSMPC_NX; ++k) {
      double v = x_hat[k];
      v = v < emsmpc_x_min[k] ? emsmpc_x_min[k] : v;
      v = v > emsmpc_x_max[k] ? emsmpc_x_max[k] : v;
      s->x_in[k] = v;
      s->dx0[k] = v - s->x0_pred[k];
    }
    for (k = 0; k < EMSMPC_NP; ++k) dp[k] = p_hat[k] - s->p_pred[k];
    set_rhs(s, s->dx0, dp);
    ok = solve(s);
    if (ok) {
      const double* oin[4] = {s->r_out, s->u_last, s->hold_on, s->hold_idle};
      double* oout[3] = {u, s->hold_on, s->hold_idle};
      d_ocp_qp_sol_get_u(0, &s->sol, s->duk);
      for (k = 0; k < EMSMPC_NU; ++k) s->r_out[k] = s->w[emsmpc_u_idx[k]] + s->duk[k];
      if (call(s, F_OUTPUT, emsmpc_output, oin, 4, oout, 3)) {
        ramp_down(s, u);
        status = EMSMPC_ERROR;
      } else {
        expand(s); /* after the output: the next preparation starts from it */
      }
    } else {
      /* Keep linearising along the shifted trajectory and keep the active set. */
      memcpy(s->w_sol, s->w, sizeof(s->w_sol));
      ramp_down(s, u);
      status = EMSMPC_FALLBACK_QP_FAILED;
    }
  }
  memcpy(s->u_last, u, sizeof(s->u_last));
  return status;
}

int emsmpc_rti_iterations(const emsmpc_rti* s) { return s->iterations; }
int emsmpc_rti_exitflag(const emsmpc_rti* s) { return s->exitflag; }
const double* emsmpc_rti_w(const emsmpc_rti* s) { return s->w; }
const double* emsmpc_rti_r(const emsmpc_rti* s) { return s->r_out; }
const double* emsmpc_rti_solution(const emsmpc_rti* s) { return s->w_sol; }
const double* emsmpc_rti_phases(const emsmpc_rti* s) { return s->phase_s; }
