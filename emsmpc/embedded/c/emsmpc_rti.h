/* emsmpc's RTI step in C: the API.
 *
 * One sample of a 20 ms stimulation period is two calls:
 *
 *   emsmpc_rti_prepare(s, q_ref, qd_ref, p)   after the last command went out: shift the
 *                                             last solution, linearise, condense (HPIPM);
 *                                             with DAQP (EMSMPC_QP_HPIPM 0) also factor
 *                                             the QP and solve it at the predicted state;
 *   emsmpc_rti_feedback(s, x_hat, p_hat, u)   when the state estimate arrives: move the
 *                                             QP's linear term and bounds, solve (DAQP
 *                                             from the prepared active set, or HPIPM's
 *                                             interior point from the last solution),
 *                                             write the stimulation.
 *
 * Units: SI and radians (q_ref rad, qd_ref rad/s); u is the normalised stimulation
 * intensity per muscle group in [0, u_cap], within the safety layer's ceiling and rate
 * limit whatever the solver did (a failed, unprepared or non-finite sample ramps down
 * and says so in the status). Array shapes are the macros of emsmpc_dims.h (generated
 * for one problem): q_ref and qd_ref row-major (EMSMPC_N + 1, EMSMPC_NQ), p and p_hat
 * (EMSMPC_NP), x_hat (EMSMPC_NX), u (EMSMPC_NU).
 *
 * Memory: emsmpc_rti_create allocates everything once (the QP's matrices, CasADi's work
 * vectors, HPIPM's and DAQP's workspaces); prepare and feedback allocate nothing.
 */
#ifndef EMSMPC_RTI_H
#define EMSMPC_RTI_H

#ifdef __cplusplus
extern "C" {
#endif

#include "emsmpc_dims.h"

/* Status of emsmpc_rti_feedback (and of prepare, where it applies). */
#define EMSMPC_OK 0
#define EMSMPC_FALLBACK_QP_FAILED 1   /* the QP failed: u ramps down from the last output */
#define EMSMPC_FALLBACK_NOT_PREPARED 2 /* no prepared QP for this sample: u ramps down */
#define EMSMPC_ERROR 3                /* a generated function or DAQP's set-up failed */
#define EMSMPC_FALLBACK_BAD_ESTIMATE 4 /* x_hat or p_hat not finite: u ramps down */
#define EMSMPC_FALLBACK_NEW_PARAMETERS 5 /* p_hat is not the preparation's p, and the step
                                          * has no parameter sensitivities: u ramps down */

typedef struct emsmpc_rti emsmpc_rti;

/* A step whose first linearisation point is w_init (EMSMPC_NW: a converged plan), with
 * u_last (EMSMPC_NU) the last stimulation sent (zeros: none). NULL when out of memory. */
emsmpc_rti* emsmpc_rti_create(const double* w_init, const double* u_last);
void emsmpc_rti_free(emsmpc_rti* s);

/* The preparation phase; returns EMSMPC_OK or EMSMPC_ERROR. */
int emsmpc_rti_prepare(emsmpc_rti* s, const double* q_ref, const double* qd_ref,
                       const double* p);

/* The preparation at a given linearisation point w (EMSMPC_NW, not shifted or clipped)
 * with the previous control's recruitment r_prev (EMSMPC_NU): for a caller that keeps
 * the trajectory itself (emsmpc's Python controller with the C step as its QP). */
int emsmpc_rti_prepare_at(emsmpc_rti* s, const double* w, const double* r_prev,
                          const double* q_ref, const double* qd_ref, const double* p);

/* The feedback phase: writes u (EMSMPC_NU) and returns a status above. */
int emsmpc_rti_feedback(emsmpc_rti* s, const double* x_hat, const double* p_hat, double* u);

/* The QP solver's iterations and exit flag of the last feedback solve (DAQP: > 0
 * solved; HPIPM: 0 solved). */
int emsmpc_rti_iterations(const emsmpc_rti* s);
int emsmpc_rti_exitflag(const emsmpc_rti* s);

/* The current linearisation point (EMSMPC_NW), and the planned first control (EMSMPC_NU,
 * the recruitment before the output map) of the last successful feedback. */
const double* emsmpc_rti_w(const emsmpc_rti* s);
const double* emsmpc_rti_r(const emsmpc_rti* s);

/* The decision vector (EMSMPC_NW) the next preparation shifts: after a successful
 * feedback the linearisation point plus the QP's step, after a failed one the point. */
const double* emsmpc_rti_solution(const emsmpc_rti* s);

/* The last preparation's phases, s (built with -DEMSMPC_TIMING; zeros otherwise): the
 * generated stage data (shift, linearisation, cost gradient), the stage QP (collocation
 * elimination, HPIPM's stage blocks), HPIPM's condensing (partial with HPIPM's IPM), and
 * with DAQP the least-distance form (LAPACK), DAQP's update and the solve at the
 * predicted state (zeros with HPIPM's IPM). */
#define EMSMPC_N_PHASES 6
const double* emsmpc_rti_phases(const emsmpc_rti* s);

#ifdef __cplusplus
}
#endif
#endif
