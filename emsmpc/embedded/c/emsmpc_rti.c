/* emsmpc's RTI step in C (see emsmpc_rti.h): the generated CasADi functions of
 * emsmpc_step_gen.c (linearisation, condensing, feedback data, expansion, output map)
 * around DAQP's C library, which solves the dense QP in the controls' step du:
 *
 *   min 1/2 du' H du + f' du   s.t.   lu <= du <= hu,   la <= A du <= ha (soft rows).
 *
 * DAQP is set up once (it allocates there); every preparation then refreshes its
 * least-distance form in place (update_ldp) and re-activates the last active set, so
 * the solve at the predicted state and the feedback's start warm.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include <daqp/api.h>
#include <daqp/auxiliary.h>
#include <daqp/daqp.h>
#include <daqp/utils.h>

#include "emsmpc_rti.h"
#include "emsmpc_step_gen.h"

#define N_BOUNDS (EMSMPC_NDU + EMSMPC_NA)

struct emsmpc_rti {
  /* linearisation point, last solution, and the prepared QP */
  double w[EMSMPC_NW], w_sol[EMSMPC_NW];
  double H[EMSMPC_NDU * EMSMPC_NDU], f[EMSMPC_NDU], A[EMSMPC_NA * EMSMPC_NDU];
  double la[EMSMPC_NA], ha[EMSMPC_NA], lu[EMSMPC_NDU], hu[EMSMPC_NDU];
  double Fx[EMSMPC_NDU * EMSMPC_NX], Fp[EMSMPC_NDU * EMSMPC_NP];
  double Ax[EMSMPC_NA * EMSMPC_NX], Ap[EMSMPC_NA * EMSMPC_NP];
  double W[EMSMPC_W_NNZ], x0_pred[EMSMPC_NX], p_pred[EMSMPC_NP];
  /* feedback */
  double f_fb[EMSMPC_NDU], la_fb[EMSMPC_NA], ha_fb[EMSMPC_NA], d[EMSMPC_NX + EMSMPC_NP];
  double du[EMSMPC_NDU], lam[N_BOUNDS], r_prev[EMSMPC_NU], r0[EMSMPC_NU];
  double u_last[EMSMPC_NU], hold_on[EMSMPC_NU], hold_idle[EMSMPC_NU];
  double bupper[N_BOUNDS], blower[N_BOUNDS];
  int sense[N_BOUNDS];
  int prepared, solved, daqp_ready, iterations, exitflag;
  /* DAQP */
  DAQPProblem qp;
  DAQPWorkspace work;
  DAQPResult res;
  /* CasADi's work vectors, sized for the largest function */
  const casadi_real** arg;
  casadi_real** resv;
  casadi_int* iw;
  casadi_real* wk;
  int mem[5];
};

typedef int (*casadi_fn)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);

enum { F_PREPARE, F_FEEDBACK, F_EXPAND, F_OUTPUT, F_DRIVE };

static int call(emsmpc_rti* s, int which, casadi_fn fn, const double** in, int n_in,
                double** out, int n_out) {
  int i;
  for (i = 0; i < n_in; ++i) s->arg[i] = in[i];
  for (i = 0; i < n_out; ++i) s->resv[i] = out[i];
  return fn(s->arg, s->resv, s->iw, s->wk, s->mem[which]);
}

static double clip_inf(double v) {
  if (v > DAQP_INF) return DAQP_INF;
  if (v < -DAQP_INF) return -DAQP_INF;
  return v;
}

/* Bounds of DAQP's constraints: the controls' simple bounds, then the rows. */
static void write_bounds(emsmpc_rti* s, const double* la, const double* ha) {
  int i;
  for (i = 0; i < EMSMPC_NDU; ++i) {
    s->blower[i] = clip_inf(s->lu[i]);
    s->bupper[i] = clip_inf(s->hu[i]);
  }
  for (i = 0; i < EMSMPC_NA; ++i) {
    s->blower[EMSMPC_NDU + i] = clip_inf(la[i]);
    s->bupper[EMSMPC_NDU + i] = clip_inf(ha[i]);
  }
}

emsmpc_rti* emsmpc_rti_create(const double* w_init, const double* u_last) {
  casadi_int a, r, i_w, r_w, max_a = 0, max_r = 0, max_iw = 0, max_w = 0;
  int k;
  int (*work_fns[5])(casadi_int*, casadi_int*, casadi_int*, casadi_int*) = {
      emsmpc_prepare_work, emsmpc_feedback_work, emsmpc_expand_work, emsmpc_output_work,
      emsmpc_drive_work};
  emsmpc_rti* s = (emsmpc_rti*)calloc(1, sizeof(emsmpc_rti));
  if (!s) return NULL;
  for (k = 0; k < 5; ++k) {
    work_fns[k](&a, &r, &i_w, &r_w);
    if (a > max_a) max_a = a;
    if (r > max_r) max_r = r;
    if (i_w > max_iw) max_iw = i_w;
    if (r_w > max_w) max_w = r_w;
  }
  s->arg = (const casadi_real**)calloc(max_a + 1, sizeof(casadi_real*));
  s->resv = (casadi_real**)calloc(max_r + 1, sizeof(casadi_real*));
  s->iw = (casadi_int*)calloc(max_iw + 1, sizeof(casadi_int));
  s->wk = (casadi_real*)calloc(max_w + 1, sizeof(casadi_real));
  if (!s->arg || !s->resv || !s->iw || !s->wk) {
    emsmpc_rti_free(s);
    return NULL;
  }
  emsmpc_prepare_incref();
  emsmpc_feedback_incref();
  emsmpc_expand_incref();
  emsmpc_output_incref();
  emsmpc_drive_incref();
  s->mem[F_PREPARE] = emsmpc_prepare_checkout();
  s->mem[F_FEEDBACK] = emsmpc_feedback_checkout();
  s->mem[F_EXPAND] = emsmpc_expand_checkout();
  s->mem[F_OUTPUT] = emsmpc_output_checkout();
  s->mem[F_DRIVE] = emsmpc_drive_checkout();
  memcpy(s->w_sol, w_init, sizeof(s->w_sol));
  for (k = 0; k < EMSMPC_NU; ++k) s->u_last[k] = u_last ? u_last[k] : 0.0;
  /* The controls' bounds are hard, the activation rows soft (a linearised activation
   * can cross 0 where the nonlinear one cannot). */
  for (k = 0; k < N_BOUNDS; ++k) s->sense[k] = k < EMSMPC_NDU ? 0 : SOFT;
  s->qp.n = EMSMPC_NDU;
  s->qp.m = N_BOUNDS;
  s->qp.ms = EMSMPC_NDU;
  s->qp.H = s->H;
  s->qp.f = s->f;
  s->qp.A = s->A;
  s->qp.bupper = s->bupper;
  s->qp.blower = s->blower;
  s->qp.sense = s->sense;
  s->res.x = s->du;
  s->res.lam = s->lam;
  return s;
}

void emsmpc_rti_free(emsmpc_rti* s) {
  if (!s) return;
  if (s->daqp_ready) {
    free_daqp_workspace(&s->work);
    free_daqp_ldp(&s->work);
  }
  if (s->wk) {
    emsmpc_prepare_release(s->mem[F_PREPARE]);
    emsmpc_feedback_release(s->mem[F_FEEDBACK]);
    emsmpc_expand_release(s->mem[F_EXPAND]);
    emsmpc_output_release(s->mem[F_OUTPUT]);
    emsmpc_drive_release(s->mem[F_DRIVE]);
    emsmpc_prepare_decref();
    emsmpc_feedback_decref();
    emsmpc_expand_decref();
    emsmpc_output_decref();
    emsmpc_drive_decref();
  }
  free(s->arg);
  free(s->resv);
  free(s->iw);
  free(s->wk);
  free(s);
}

int emsmpc_rti_prepare(emsmpc_rti* s, const double* q_ref, const double* qd_ref,
                       const double* p) {
  int flag;
  s->prepared = 0;
  if (s->solved) {
    /* The last sample's solution: the linearisation point plus the whole step. */
    const double* in[4] = {s->w, s->W, s->d, s->du};
    double* out[1] = {s->w_sol};
    if (call(s, F_EXPAND, emsmpc_expand, in, 4, out, 1)) return EMSMPC_ERROR;
    s->solved = 0;
  }
  {
    const double* in[1] = {s->u_last};
    double* out[1] = {s->r_prev};
    if (call(s, F_DRIVE, emsmpc_drive, in, 1, out, 1)) return EMSMPC_ERROR;
  }
  {
    const double* in[5] = {s->w_sol, q_ref, qd_ref, s->r_prev, p};
    double* out[14] = {s->w,  s->H,  s->f,  s->A,  s->la, s->ha, s->lu,
                       s->hu, s->Fx, s->Fp, s->Ax, s->Ap, s->W,  s->x0_pred};
    if (call(s, F_PREPARE, emsmpc_prepare, in, 5, out, 14)) return EMSMPC_ERROR;
  }
  memcpy(s->p_pred, p, sizeof(s->p_pred));
  write_bounds(s, s->la, s->ha);
  if (!s->daqp_ready) {
    /* Once: DAQP allocates its workspace and forms the least-distance problem. */
    memset(&s->work, 0, sizeof(s->work));
    flag = setup_daqp(&s->qp, &s->work, NULL);
    if (flag < 0) return EMSMPC_ERROR;
    s->work.settings->iter_limit = 2000; /* a cold start on L5 took up to 120 */
    s->work.settings->eps_prox = 0.0;    /* H is positive definite */
    s->daqp_ready = 1;
  } else {
    /* New H and A: refactor in place, then re-add the last active set (its
     * factorisation belonged to the old matrices). */
    flag = update_ldp(UPDATE_Rinv + UPDATE_M + UPDATE_v + UPDATE_d, &s->work);
    if (flag < 0) return EMSMPC_ERROR;
    reset_daqp_workspace(&s->work);
    activate_constraints(&s->work);
  }
  /* Solved at the predicted state: the feedback starts from this active set. */
  daqp_solve(&s->res, &s->work);
  s->prepared = 1;
  return EMSMPC_OK;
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

int emsmpc_rti_feedback(emsmpc_rti* s, const double* x_hat, const double* p_hat, double* u) {
  int k, status = EMSMPC_OK, finite = 1;
  for (k = 0; k < EMSMPC_NX; ++k) finite = finite && isfinite(x_hat[k]);
  for (k = 0; k < EMSMPC_NP; ++k) finite = finite && isfinite(p_hat[k]);
  if (!finite) {
    /* A NaN would be clipped into the bounds and planned on: refuse it. */
    s->prepared = 0;
    ramp_down(s, u);
    status = EMSMPC_FALLBACK_BAD_ESTIMATE;
  } else if (!s->prepared) {
    ramp_down(s, u);
    status = EMSMPC_FALLBACK_NOT_PREPARED;
  } else {
    const double* in[11] = {s->f,  s->Fx, s->Fp, s->la, s->ha, s->Ax,
                            s->Ap, s->x0_pred, s->p_pred, x_hat, p_hat};
    double* out[4] = {s->f_fb, s->la_fb, s->ha_fb, s->d};
    s->prepared = 0;
    if (call(s, F_FEEDBACK, emsmpc_feedback, in, 11, out, 4)) {
      ramp_down(s, u);
      status = EMSMPC_ERROR;
    } else {
      write_bounds(s, s->la_fb, s->ha_fb);
      s->qp.f = s->f_fb;
      if (update_ldp(UPDATE_v + UPDATE_d, &s->work) < 0) {
        s->res.exitflag = EXIT_INFEASIBLE; /* bounds crossed: not solved */
        s->res.iter = 0;
      } else {
        s->work.reuse_ind = 0; /* the right-hand side changed */
        daqp_solve(&s->res, &s->work);
      }
      s->qp.f = s->f;
      s->iterations = s->res.iter;
      s->exitflag = s->res.exitflag;
      for (k = 0; k < EMSMPC_NDU && s->res.exitflag > 0; ++k)
        if (!isfinite(s->du[k])) s->res.exitflag = -100;
      if (s->res.exitflag > 0) {
        const double* oin[4] = {s->r0, s->u_last, s->hold_on, s->hold_idle};
        double* oout[3] = {u, s->hold_on, s->hold_idle};
        for (k = 0; k < EMSMPC_NU; ++k) s->r0[k] = s->w[emsmpc_u_first[k]] + s->du[k];
        if (call(s, F_OUTPUT, emsmpc_output, oin, 4, oout, 3)) {
          ramp_down(s, u);
          status = EMSMPC_ERROR;
        } else {
          s->solved = 1;
        }
      } else {
        /* Keep linearising along the shifted trajectory and keep the active set. */
        memcpy(s->w_sol, s->w, sizeof(s->w_sol));
        ramp_down(s, u);
        status = EMSMPC_FALLBACK_QP_FAILED;
      }
    }
  }
  memcpy(s->u_last, u, sizeof(s->u_last));
  return status;
}

int emsmpc_rti_iterations(const emsmpc_rti* s) { return s->iterations; }
int emsmpc_rti_exitflag(const emsmpc_rti* s) { return s->exitflag; }
const double* emsmpc_rti_w(const emsmpc_rti* s) { return s->w; }
const double* emsmpc_rti_r(const emsmpc_rti* s) { return s->r0; }
