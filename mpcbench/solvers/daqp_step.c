/* One constrained MPC step in C: the QP data map, DAQP's solve, the applied input.
 *
 * mpcbench/solvers/daqp_compiled.py builds this file with DAQP's own C sources
 * (daqp_csrc/, MIT licence) into one shared library and calls it through ctypes. Every
 * array lives in numpy buffers that the Python side allocates once per run and keeps
 * alive; the struct below only points into them.
 *
 *   mpcb_new   DAQP's workspace, set up once per run from H, A and the first step's data
 *              (H factored, A transformed): what daqp.Model.setup does
 *   mpcb_bind  the affine data map data = M p (CSR over p = [step data | history | 1])
 *              and where the input and the history sit
 *   mpcb_solve clip the bounds to DAQP's infinity, update the LDP (f and the bounds
 *              only), solve warm-started from the last working set (or from an empty one
 *              when cold): what daqp.Model.update + solve do
 *   mpcb_step  the whole step: the map, mpcb_solve, u = the first planned move (plus
 *              u(k-1) for an incremental QP), then the history (x(k-1), u(k-1)) for the
 *              next step
 *   mpcb_free  the workspace
 */
#include <math.h>
#include <stdlib.h>
#include <time.h>

#include "api.h"
#include "constants.h"
#include "types.h"

typedef struct {
    int n, m, ms;          /* variables, DAQP constraints (box first), box entries (= n) */
    int warm;              /* keep DAQP's working set from step to step */
    double *data;          /* f | lb | lower | ub | upper (mpcbench.qp.QPStep.BUFFER_ORDER) */
    double *bupper, *blower, *x, *lam;
    int *cold_sense;       /* zeros: an empty working set */
    int *info;             /* out: exitflag, iterations, ns of the data update, ns of the solve */
    DAQPWorkspace *work;
    DAQPProblem qp;
    /* the data map and the step (mpcb_bind) */
    int rows;
    const int *row_start, *col;
    const double *val;
    double *p;
    int nx, nu, x_at, x_prev_at, u_prev_at, move_at, incremental;
    double *u;
} mpcb_step_t;

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

/* settings: primal_tol, dual_tol, zero_tol, pivot_tol, progress_tol, cycle_tol,
 * iter_limit, eps_prox (daqp_settings.KEYS). data, bupper and blower hold the first
 * step's data (bounds clipped); *flag is setup_daqp's exit flag. */
void *mpcb_new(int n, int mA, double *H, double *A, double *data, double *bupper,
               double *blower, double *x, double *lam, int *cold_sense, int *info,
               const double *settings, int warm, int *flag) {
    mpcb_step_t *s = calloc(1, sizeof(mpcb_step_t));
    double setup_time = 0;
    if (s == NULL) { *flag = -100; return NULL; }
    s->work = calloc(1, sizeof(DAQPWorkspace));
    if (s->work == NULL) { free(s); *flag = -100; return NULL; }
    s->n = n; s->m = n + mA; s->ms = n; s->warm = warm;
    s->data = data; s->bupper = bupper; s->blower = blower; s->x = x; s->lam = lam;
    s->cold_sense = cold_sense; s->info = info;
    allocate_daqp_settings(s->work);
    s->work->settings->primal_tol = settings[0];
    s->work->settings->dual_tol = settings[1];
    s->work->settings->zero_tol = settings[2];
    s->work->settings->pivot_tol = settings[3];
    s->work->settings->progress_tol = settings[4];
    s->work->settings->cycle_tol = (int)settings[5];
    s->work->settings->iter_limit = (int)settings[6];
    s->work->settings->eps_prox = settings[7];
    s->qp.n = n; s->qp.m = n + mA; s->qp.ms = n;
    s->qp.H = H; s->qp.f = data; s->qp.A = mA ? A : NULL;
    s->qp.bupper = bupper; s->qp.blower = blower; s->qp.sense = cold_sense;
    s->qp.break_points = NULL; s->qp.nh = 0; s->qp.problem_type = 0;
    *flag = setup_daqp_main(&s->qp, s->work, &setup_time, 0);
    if (*flag < 0) {  /* setup_daqp_main freed what it allocated, settings included */
        free(s->work);
        free(s);
        return NULL;
    }
    return s;
}

void mpcb_bind(void *handle, int rows, const int *row_start, const int *col,
               const double *val, double *p, int nx, int nu, int x_at, int x_prev_at,
               int u_prev_at, int move_at, int incremental, double *u) {
    mpcb_step_t *s = handle;
    s->rows = rows; s->row_start = row_start; s->col = col; s->val = val; s->p = p;
    s->nx = nx; s->nu = nu; s->x_at = x_at; s->x_prev_at = x_prev_at;
    s->u_prev_at = u_prev_at; s->move_at = move_at; s->incremental = incremental; s->u = u;
}

static int solve_from(mpcb_step_t *s, long long start) {
    int i, flag, mask = DAQP_UPDATE_v | DAQP_UPDATE_d;
    const int n = s->n, m = s->m;
    const double *lo = s->data + n, *hi = s->data + 2 * n + (m - n);
    long long updated;
    DAQPResult res = {s->x, s->lam, 0, 0, 0, 0, 0, 0, 0};
    for (i = 0; i < m; i++) {  /* np.maximum / np.minimum semantics: a NaN stays NaN */
        s->blower[i] = lo[i] < -DAQP_INF ? -DAQP_INF : lo[i];
        s->bupper[i] = hi[i] > DAQP_INF ? DAQP_INF : hi[i];
    }
    if (!s->warm) mask |= DAQP_UPDATE_sense;  /* qp.sense is cold_sense: start empty */
    flag = daqp_update_ldp(mask, s->work, &s->qp);
    updated = now_ns();
    if (flag < 0) {  /* the bounds cross, say: no solve on an LDP that was not formed */
        for (i = 0; i < n; i++) s->x[i] = NAN;
        res.exitflag = flag;
    } else {
        daqp_solve(&res, s->work);
    }
    s->info[0] = res.exitflag;
    s->info[1] = res.iter;
    s->info[2] = (int)(updated - start);
    s->info[3] = (int)(now_ns() - updated);
    return res.exitflag;
}

int mpcb_solve(void *handle) { return handle ? solve_from(handle, now_ns()) : -100; }

int mpcb_step(void *handle) {
    mpcb_step_t *s = handle;
    long long start;
    const double *p;
    int i, k, flag;
    if (s == NULL) return -100;  /* no workspace: setup failed */
    start = now_ns();
    p = s->p;
    for (i = 0; i < s->rows; i++) {
        double acc = 0.0;
        for (k = s->row_start[i]; k < s->row_start[i + 1]; k++) acc += s->val[k] * p[s->col[k]];
        s->data[i] = acc;
    }
    flag = solve_from(s, start);
    for (i = 0; i < s->nu; i++) {
        double u = s->x[s->move_at + i];
        s->u[i] = s->incremental ? s->p[s->u_prev_at + i] + u : u;
    }
    for (i = 0; i < s->nx; i++) s->p[s->x_prev_at + i] = s->p[s->x_at + i];
    for (i = 0; i < s->nu; i++) s->p[s->u_prev_at + i] = s->u[i];
    return flag;
}

void mpcb_free(void *handle) {
    mpcb_step_t *s = handle;
    if (s == NULL) return;
    free_daqp_workspace(s->work);
    free_daqp_ldp(s->work);
    free(s->work);
    free(s);
}
