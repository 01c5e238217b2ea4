/* autobal's integrator driver: SUNDIALS CVODES and IDAS called directly from C on the model's
 * compiled functions (no CasADi, no Python between steps).
 *
 * Model independent: the caller (runtime/engine/direct.py) passes the addresses of the generated
 * library's CasADi C API (<name>, <name>_work, <name>_sparsity_out) for the registry functions the
 * method needs; sizes and sparsity patterns are read from them here.  Everything is allocated per
 * call and freed before returning, so calls are reentrant (no globals).
 *
 *   ab_cvodes: x' = f(x, p) with x = [q; q_d] (2N): BDF with Newton on the compiled df/dx (dense LU),
 *              or Adams-Moulton with fixed-point iteration (no Jacobian); and
 *              optionally forward sensitivities S' = (df/dx) S (the state-transition matrix), in
 *              the error test or not (not: the steps, so x, are those of the run without them).
 *   ab_idas:   F(y, y') = [q' - q_d; E(q, q_d, q_d')] = 0 with y = [q; q_d]; the Newton systems
 *              with dF/dy + cj dF/dy' = [cj I, -I; dE/dq, dE/dq_d + cj M] are reduced to N x N
 *              (reduced_solve) and solved by the Schur complement on the hub of K's block-arrow
 *              (a single block: a dense LU of K).
 *
 * SUNDIALS 7.9 as the SUNDIALS team's PyPI wheel sundials4py ships it (headers and static libraries,
 * built optimised), linked statically into this library with its symbols hidden
 * (-Wl,--exclude-libs,ALL), so that CasADi's own, older SUNDIALS in the same process cannot interpose.
 * The vector kernels are SUNDIALS's serial ones with its fused operations enabled; the dense LU
 * (for the first-order form's N x N reduction) and the block-arrow solve are the driver's own.
 *
 * Return value: 0 on success, else the SUNDIALS flag (< 0), -1000 for a bad argument, NOT_ARROW for a
 * pattern the block-arrow solve cannot take, or -2000 when
 * the progress callback asked to stop; stats[0] is then the time reached and msg holds the
 * integrator's last error message.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <cvodes/cvodes.h>
#include <idas/idas.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_config.h>
#include <sundials/sundials_version.h>
#include <sundials/sundials_context.h>
#include <sundials/sundials_logger.h>
#include <sunmatrix/sunmatrix_dense.h>
#include <sunmatrix/sunmatrix_sparse.h>
#include <sunnonlinsol/sunnonlinsol_fixedpoint.h>

#if SUNDIALS_VERSION_MAJOR != 7 || SUNDIALS_VERSION_MINOR != 9
#error "autobal's driver needs SUNDIALS 7.9 (the Python hooks below are that release's internal list)"
#endif

/* The wheel's libraries were built with SUNDIALS's Python support: their destructors call these hooks
 * (defined in the sundials4py module) on each object's `python` member.  The driver never sets that
 * member, so every call gets NULL and there is nothing to free.  Hidden: they resolve the static
 * libraries' references inside this library and are never exported. */
#define AB_HOOK(name) __attribute__((visibility("hidden"))) void name(void *python) { (void)python; }
AB_HOOK(SUNContextFunctionTable_Destroy)
AB_HOOK(SUNDomEigEstimatorFunctionTable_Destroy)
AB_HOOK(SUNLinearSolverFunctionTable_Destroy)
AB_HOOK(SUNLoggerFunctionTable_Destroy)
AB_HOOK(SUNNonlinearSolverFunctionTable_Destroy)
AB_HOOK(SUNStepperFunctionTable_Destroy)
AB_HOOK(cvode_user_supplied_fn_table_destroy)
AB_HOOK(idas_user_supplied_fn_table_destroy)
#undef AB_HOOK

typedef long long ci; /* casadi_int of the generated code */
typedef int (*cfun_t)(const double **arg, double **res, ci *iw, double *w, int mem);
typedef int (*work_t)(ci *n_arg, ci *n_res, ci *n_iw, ci *n_w);
typedef const ci *(*sparsity_t)(ci i);
/* Called with the time reached, at output grid points at most every PROGRESS_S of wall time; nonzero
 * stops the run (the caller's way to honour Ctrl-C and to move a progress bar while a long phase
 * runs in C). */
typedef int (*progress_t)(double t);
#define PROGRESS_S 0.1
#define INTERRUPTED -2000
#define NOT_ARROW -1002 /* the pattern couples two components (or the components do not cover N) */

static double wall_now(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* after grid point t: call progress when due; INTERRUPTED if it asks to stop */
static int tick(progress_t progress, double *last, double t) {
  if (!progress) return 0;
  double now = wall_now();
  if (now - *last < PROGRESS_S) return 0;
  *last = now;
  return progress(t) ? INTERRUPTED : 0;
}

/* A serial vector with SUNDIALS's fused operations (one pass over the data for a linear combination);
 * clones inherit them, so every vector an integrator makes from y has them. */
static N_Vector new_vector(sunindextype n, SUNContext ctx) {
  N_Vector v = N_VNew_Serial(n, ctx);
  if (v && N_VEnableFusedOps_Serial(v, SUNTRUE)) { N_VDestroy(v); return NULL; }
  return v;
}

/* LU with partial pivoting of the column-major n x n a (in place); 1 if singular */
static int lu_factor(double *a, ci n, ci *piv) {
  for (ci k = 0; k < n; k++) {
    ci p = k;
    for (ci i = k + 1; i < n; i++)
      if (fabs(a[i + k * n]) > fabs(a[p + k * n])) p = i;
    piv[k] = p;
    if (a[p + k * n] == 0.0) return 1;
    if (p != k)
      for (ci j = 0; j < n; j++) { double t = a[k + j * n]; a[k + j * n] = a[p + j * n]; a[p + j * n] = t; }
    double inv = 1.0 / a[k + k * n];
    for (ci i = k + 1; i < n; i++) a[i + k * n] *= inv;
    for (ci j = k + 1; j < n; j++) {
      double akj = a[k + j * n];
      if (akj != 0.0)
        for (ci i = k + 1; i < n; i++) a[i + j * n] -= a[i + k * n] * akj;
    }
  }
  return 0;
}

/* b := A^-1 b from lu_factor's LU (the row interchanges, made on whole rows, all come first) */
static void lu_solve(const double *a, ci n, const ci *piv, double *b) {
  for (ci k = 0; k < n; k++)
    if (piv[k] != k) { double t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t; }
  for (ci k = 0; k < n; k++) {
    double bk = b[k];
    if (bk != 0.0)
      for (ci i = k + 1; i < n; i++) b[i] -= a[i + k * n] * bk;
  }
  for (ci k = n - 1; k >= 0; k--) {
    b[k] /= a[k + k * n];
    for (ci i = 0; i < k; i++) b[i] -= a[i + k * n] * b[k];
  }
}

/* Dense LU on the driver's lu_factor / lu_solve, for CVODES's Newton matrix I - gamma df/dx: the
 * SUNDIALS dense solver is built without optimisation too, and the sensitivities back-substitute
 * through it once per tangent and iteration.  On x = [q; q_d], f = [q_d; f2] the matrix is
 * [I, c I; D, E] (c = -gamma): then u + c v = b1 and D u + E v = b2 give (E - c D) v = b2 - D b1 and
 * u = b1 - c v, an N x N factorisation and solve instead of 2N x 2N.  The setup checks that form,
 * exactly, and factors the whole matrix otherwise. */
typedef struct {
  ci n, h;      /* the size; h = n / 2 when reduced, else 0 */
  double c;     /* reduced: the upper right block's diagonal */
  double *lu;   /* n x n, or the h x h LU of E - c D */
  double *D;    /* reduced: h x h */
  double *r;    /* reduced: h */
  ci *piv;
} dense_t;

/* c when the column-major n x n a is [I, c I; D, E] (n even), else NAN */
static double first_order_form(const double *a, ci n) {
  if (n % 2) return NAN;
  ci h = n / 2;
  double c = a[0 + h * n];
  for (ci j = 0; j < n; j++)
    for (ci i = 0; i < h; i++) {
      double want = j < h ? (i == j ? 1.0 : 0.0) : (i == j - h ? c : 0.0);
      if (a[i + j * n] != want) return NAN;
    }
  return c;
}

/* The driver's linear solvers: matrix-based ("direct") SUNLinearSolvers with its own setup and solve */
typedef int (*ls_setup_t)(SUNLinearSolver, SUNMatrix);
typedef int (*ls_solve_t)(SUNLinearSolver, SUNMatrix, N_Vector, N_Vector, sunrealtype);
static SUNLinearSolver_Type ls_type(SUNLinearSolver S) { (void)S; return SUNLINEARSOLVER_DIRECT; }
static SUNLinearSolver_ID ls_id(SUNLinearSolver S) { (void)S; return SUNLINEARSOLVER_CUSTOM; }
static int ls_initialize(SUNLinearSolver S) { (void)S; return SUN_SUCCESS; }

static SUNLinearSolver custom_solver(SUNContext ctx, ls_setup_t setup, ls_solve_t solve, int (*free_fn)(SUNLinearSolver)) {
  SUNLinearSolver S = SUNLinSolNewEmpty(ctx);
  if (!S) return NULL;
  S->ops->gettype = ls_type;
  S->ops->getid = ls_id;
  S->ops->initialize = ls_initialize;
  S->ops->setup = setup;
  S->ops->solve = solve;
  S->ops->free = free_fn;
  return S;
}

static int dense_setup(SUNLinearSolver S, SUNMatrix A) {
  dense_t *c = S->content;
  ci n = c->n;
  if (SUNDenseMatrix_Rows(A) != n || SUNDenseMatrix_Columns(A) != n) return SUN_ERR_ARG_INCOMPATIBLE;
  const double *a = SUNDenseMatrix_Data(A);
  double cc = first_order_form(a, n);
  if (isnan(cc)) {
    c->h = 0;
    memcpy(c->lu, a, (size_t)(n * n) * sizeof(double));
    return lu_factor(c->lu, n, c->piv) ? SUNLS_LUFACT_FAIL : SUN_SUCCESS;
  }
  ci h = c->h = n / 2;
  c->c = cc;
  for (ci j = 0; j < h; j++)
    for (ci i = 0; i < h; i++) {
      double d = a[h + i + j * n];
      c->D[i + j * h] = d;
      c->lu[i + j * h] = a[h + i + (h + j) * n] - cc * d; /* E - c D */
    }
  return lu_factor(c->lu, h, c->piv) ? SUNLS_LUFACT_FAIL : SUN_SUCCESS;
}

static int dense_solve(SUNLinearSolver S, SUNMatrix A, N_Vector x, N_Vector b, sunrealtype tol) {
  (void)A; (void)tol;
  dense_t *c = S->content;
  double *xv = N_VGetArrayPointer(x);
  const double *bv = N_VGetArrayPointer(b);
  if (!c->h) {
    if (x != b) memcpy(xv, bv, (size_t)c->n * sizeof(double));
    lu_solve(c->lu, c->n, c->piv, xv);
    return SUN_SUCCESS;
  }
  ci h = c->h;
  double *r = c->r;
  memcpy(r, bv + h, (size_t)h * sizeof(double)); /* b2 - D b1 */
  for (ci j = 0; j < h; j++) {
    double bj = bv[j];
    const double *dj = c->D + j * h;
    for (ci i = 0; i < h; i++) r[i] -= dj[i] * bj;
  }
  lu_solve(c->lu, h, c->piv, r);
  for (ci i = 0; i < h; i++) { xv[i] = bv[i] - c->c * r[i]; xv[h + i] = r[i]; } /* b read first (x may be b) */
  return SUN_SUCCESS;
}

static int dense_free(SUNLinearSolver S) {
  if (!S) return SUN_SUCCESS;
  dense_t *c = S->content;
  if (c) { free(c->lu); free(c->D); free(c->r); free(c->piv); free(c); S->content = NULL; }
  SUNLinSolFreeEmpty(S);
  return SUN_SUCCESS;
}

static SUNLinearSolver dense_new(ci n, SUNContext ctx) {
  SUNLinearSolver S = custom_solver(ctx, dense_setup, dense_solve, dense_free);
  if (!S) return NULL;
  dense_t *c = calloc(1, sizeof *c);
  S->content = c;
  if (!c || !(c->lu = malloc((size_t)(n * n) * sizeof(double))) || !(c->piv = malloc((size_t)n * sizeof(ci))) ||
      !(c->D = malloc((size_t)(n * n / 4 + 1) * sizeof(double))) || !(c->r = malloc((size_t)(n / 2 + 1) * sizeof(double)))) {
    dense_free(S);
    return NULL;
  }
  c->n = n;
  return S;
}

/* One function of the generated library: entry points, work arrays, output patterns. */
typedef struct {
  cfun_t fn;
  const double **arg;
  double **res;
  ci *iw;
  double *w;
  int n_out;
  ci nrow[3], ncol[3], nnz[3];
  ci *colind[3], *row[3]; /* compressed column, expanded from CasADi's compact dense form */
  double *val[3];
} ab_fun;

static void fun_free(ab_fun *f) {
  free(f->arg);
  free(f->res);
  free(f->iw);
  free(f->w);
  for (int i = 0; i < f->n_out; i++) {
    free(f->colind[i]);
    free(f->row[i]);
    free(f->val[i]);
  }
  memset(f, 0, sizeof *f);
}

static int fun_init(ab_fun *f, void *fn, void *work, void *sparsity_out, int n_out) {
  memset(f, 0, sizeof *f);
  ci n_arg, n_res, n_iw, n_w;
  if (!fn || !work || !sparsity_out || ((work_t)work)(&n_arg, &n_res, &n_iw, &n_w)) return -1;
  f->fn = (cfun_t)fn;
  f->arg = calloc(n_arg > 0 ? n_arg : 1, sizeof *f->arg);
  f->res = calloc(n_res > 0 ? n_res : 1, sizeof *f->res);
  f->iw = calloc(n_iw > 0 ? n_iw : 1, sizeof *f->iw);
  f->w = calloc(n_w > 0 ? n_w : 1, sizeof *f->w);
  f->n_out = n_out;
  if (!f->arg || !f->res || !f->iw || !f->w) return -1;
  for (int i = 0; i < n_out; i++) {
    const ci *sp = ((sparsity_t)sparsity_out)(i);
    ci nr = sp[0], nc = sp[1];
    f->nrow[i] = nr;
    f->ncol[i] = nc;
    f->colind[i] = malloc((nc + 1) * sizeof(ci));
    if (!f->colind[i]) return -1;
    int dense = sp[2] == 1; /* CasADi's compact form of a dense pattern */
    for (ci j = 0; j <= nc; j++) f->colind[i][j] = dense ? j * nr : sp[2 + j];
    ci nnz = f->colind[i][nc];
    f->nnz[i] = nnz;
    f->row[i] = malloc((nnz > 0 ? nnz : 1) * sizeof(ci));
    f->val[i] = calloc(nnz > 0 ? nnz : 1, sizeof(double));
    if (!f->row[i] || !f->val[i]) return -1;
    for (ci k = 0; k < nnz; k++) f->row[i][k] = dense ? k % nr : sp[2 + nc + 1 + k];
    f->res[i] = f->val[i];
  }
  return 0;
}

static int fun_call(ab_fun *f) { return f->fn(f->arg, f->res, f->iw, f->w, 0); }

/* output i is a dense column of n entries (written straight into an N_Vector) */
static int dense_vector(const ab_fun *f, int i, ci n) {
  return f->nrow[i] == n && f->ncol[i] == 1 && f->nnz[i] == n;
}

static int all_finite(const double *v, ci n) {
  for (ci i = 0; i < n; i++)
    if (!isfinite(v[i])) return 0;
  return 1;
}

/* A scalar law v(s) and its derivative, from an array [kind, ...]:
 *   LAW_PPOLY:  [m, x_0 .. x_m, c_k3, c_k2, c_k1, c_k0 for each piece k]: v = c_k3 u^3 + c_k2 u^2 + c_k1 u
 *               + c_k0, u = s - x_k, on [x_k, x_k+1]; held at its end values, derivative 0, for s <= x_0
 *               and s >= x_m;
 *   LAW_EXP:    [a, b]: v = a exp(-max(s, 0) / b), b > 0;
 *   LAW_LINEAR: [a, b]: v = a + b s. */
#define LAW_PPOLY 1
#define LAW_EXP 2
#define LAW_LINEAR 3
typedef struct {
  int kind, m;
  const double *x, *c;
  double a, b;
} law_t;

static int law_init(law_t *v, const double *a) {
  memset(v, 0, sizeof *v);
  v->kind = (int)a[0];
  if (v->kind == LAW_PPOLY) {
    v->m = (int)a[1];
    v->x = a + 2;
    v->c = a + 2 + v->m + 1;
    return v->m >= 1 ? 0 : -1;
  }
  v->a = a[1];
  v->b = a[2];
  return v->kind == LAW_LINEAR || (v->kind == LAW_EXP && v->b > 0) ? 0 : -1;
}

static void law_eval(const law_t *v, double s, double *value, double *rate) {
  if (v->kind == LAW_LINEAR) {
    *value = v->a + v->b * s;
    *rate = v->b;
    return;
  }
  if (v->kind == LAW_EXP) {
    *value = v->a * exp(-(s > 0.0 ? s : 0.0) / v->b);
    *rate = -*value / v->b;
    return;
  }
  const double *x = v->x;
  int m = v->m;
  if (s <= x[0] || s >= x[m]) { /* held: the value at the nearer end */
    int k = s <= x[0] ? 0 : m - 1;
    const double *c = v->c + 4 * k;
    double u = s <= x[0] ? 0.0 : x[m] - x[m - 1];
    *value = ((c[0] * u + c[1]) * u + c[2]) * u + c[3];
    *rate = 0.0;
    return;
  }
  int lo = 0, hi = m; /* x[lo] <= s < x[hi] */
  while (hi - lo > 1) {
    int mid = (lo + hi) / 2;
    if (x[mid] <= s) lo = mid; else hi = mid;
  }
  const double *c = v->c + 4 * lo;
  double u = s - x[lo];
  *value = ((c[0] * u + c[1]) * u + c[2]) * u + c[3];
  *rate = (3.0 * c[0] * u + 2.0 * c[1]) * u + c[2];
}

/* A prescribed speed history (the caller's ``speed`` array, NULL for a constant speed):
 * [i_omega, i_omega_dot, law of t]; Omega(t) and its rate are written into p at each t. */
typedef struct {
  int on, i_omega, i_omega_dot;
  law_t law;
} speed_t;

static int index_ok(double i, ci n) { return i >= 0 && i < (double)n && i == (double)(ci)i; }

static int speed_init(speed_t *v, const double *a, ci n_p) {
  memset(v, 0, sizeof *v);
  if (!a) return 0;
  if (!index_ok(a[0], n_p) || !index_ok(a[1], n_p)) return -1;
  v->on = 1;
  v->i_omega = (int)a[0];
  v->i_omega_dot = (int)a[1];
  return law_init(&v->law, a + 2);
}

/* p[i_omega], p[i_omega_dot] := Omega(t), Omega'(t) */
static void speed_at(const speed_t *v, double t, double *p) {
  if (v->on) law_eval(&v->law, t, p + v->i_omega, p + v->i_omega_dot);
}

/* A limited-power drive (drive.py, DrivenModel): the speed is one more state, y = [x; Omega], with
 *   J_m Omega' = tau_m(Omega) - c_r Omega + k_t phi + c_t phi_d,
 * from the caller's ``drive`` array [J_m, c_r, i_k_t, i_c_t (in p), i_phi (in q), i_omega, i_omega_dot,
 * law of tau_m(Omega)]; Omega and Omega' are written into p from y. */
typedef struct {
  int on, i_kt, i_ct, i_phi, i_omega, i_omega_dot;
  double J_m, c_r;
  law_t torque;
  double *f0, *f1, *f2; /* n each: the Jacobian's differences */
} drive_t;

static int drive_init(drive_t *v, const double *a, ci n_p, ci nq) {
  memset(v, 0, sizeof *v);
  if (!a) return 0;
  if (!(a[0] > 0) || !(a[1] >= 0) || !index_ok(a[2], n_p) || !index_ok(a[3], n_p) || !index_ok(a[4], nq) ||
      !index_ok(a[5], n_p) || !index_ok(a[6], n_p))
    return -1;
  v->on = 1;
  v->J_m = a[0];
  v->c_r = a[1];
  v->i_kt = (int)a[2];
  v->i_ct = (int)a[3];
  v->i_phi = (int)a[4];
  v->i_omega = (int)a[5];
  v->i_omega_dot = (int)a[6];
  v->f0 = malloc((size_t)(4 * nq) * sizeof(double));
  v->f1 = malloc((size_t)(4 * nq) * sizeof(double));
  v->f2 = malloc((size_t)(4 * nq) * sizeof(double));
  if (!v->f0 || !v->f1 || !v->f2) return -1;
  return law_init(&v->torque, a + 7);
}

static void drive_free(drive_t *v) { free(v->f0); free(v->f1); free(v->f2); }

/* A law (LAW_*) at each of the n points s: its values and derivatives (for tests); 0, or -1 for a bad law */
int ab_law_at(const double *law, int n, const double *s, double *value, double *rate) {
  law_t v;
  if (!law || law_init(&v, law)) return -1;
  for (int i = 0; i < n; i++) law_eval(&v, s[i], value + i, rate + i);
  return 0;
}

typedef struct {
  ci n;               /* states (CVODES: 2N; IDAS: 2N) */
  ci nq;              /* N */
  double *p;          /* the caller's p, copied: the speed law rewrites Omega and its rate at each t */
  speed_t speed;
  drive_t drive;      /* CVODES: y = [x; Omega] when on */
  ab_fun f, jac;      /* CVODES: rhs, rhs_jacobian */
  ci *run_ptr, *run_row, *run_len, *run_at; /* CVODES sensitivities: df/dx's columns as runs of rows */
  double *jac_at;     /* CVODES: the y whose df/dx jac holds (n), when jac_valid */
  double jac_t;       /* and its t (with a speed law, df/dx depends on t too) */
  int jac_valid;
  ab_fun res, rjac, mass; /* IDAS: dynamic_residual, residual_jacobian, mass_matrix */
  int n_blocks;       /* IDAS: the hub's and each component's coordinate counts, in state order */
  const long long *blocks;
  double cj;          /* IDAS: cj of the last Jacobian (the reduced solver's matrix is at this cj) */
  char *msg;
  int msg_len;
} ab_data;

static void on_error(int line, const char *function, const char *file, const char *text, SUNErrCode code, void *user,
                     SUNContext ctx) {
  ab_data *d = user;
  (void)line; (void)file; (void)code; (void)ctx;
  if (d->msg && d->msg_len > 0) snprintf(d->msg, d->msg_len, "%s: %s", function, text);
}

/* A context whose errors go to on_error (into the caller's message buffer) and whose logger writes
 * nothing: SUNDIALS 7 logs errors and warnings to stderr by default. */
static int context_new(SUNContext *ctx, void *user) {
  SUNLogger logger = NULL;
  if (SUNContext_Create(SUN_COMM_NULL, ctx)) return -1;
  if (SUNContext_GetLogger(*ctx, &logger) || SUNLogger_SetErrorFilename(logger, "") ||
      SUNLogger_SetWarningFilename(logger, "") || SUNContext_ClearErrHandlers(*ctx) ||
      (user && SUNContext_PushErrHandler(*ctx, on_error, user))) {
    SUNContext_Free(ctx);
    return -1;
  }
  return 0;
}

/* d->p := a copy of the caller's p (n_p values) and d->speed from its speed array; -1 if bad */
static int params_init(ab_data *d, const double *p, int n_p, const double *speed) {
  if (n_p < 1 || !(d->p = malloc((size_t)n_p * sizeof(double)))) return -1;
  memcpy(d->p, p, (size_t)n_p * sizeof(double));
  return speed_init(&d->speed, speed, n_p);
}

/* The first of the sorted stops (a speed law's breaks) after t0, for integrate_to */
static int first_stop(int n_stops, const double *stops, double t0) {
  int i = 0;
  while (i < n_stops && stops[i] <= t0) i++;
  return i;
}

/* ---- CVODES ------------------------------------------------------------------------------ */

/* The drive's Omega' at y = [x; Omega] (and d Omega' / d Omega into *slope), written into p with Omega */
static double drive_at(ab_data *d, const double *y, double *slope) {
  const drive_t *v = &d->drive;
  double om = y[d->n], tau, dtau;
  law_eval(&v->torque, om, &tau, &dtau);
  double rate = (tau - v->c_r * om + d->p[v->i_kt] * y[v->i_phi] + d->p[v->i_ct] * y[d->nq + v->i_phi]) / v->J_m;
  if (slope) *slope = (dtau - v->c_r) / v->J_m;
  d->p[v->i_omega] = om;
  d->p[v->i_omega_dot] = rate;
  return rate;
}

/* f(x, p) into out (n) */
static int rhs_into(ab_data *d, const double *x, double *out) {
  d->f.arg[0] = x;
  d->f.arg[1] = d->p;
  d->f.res[0] = out;
  return fun_call(&d->f);
}

static int cv_rhs(sunrealtype t, N_Vector y, N_Vector ydot, void *user) {
  ab_data *d = user;
  double *yv = N_VGetArrayPointer(y), *out = N_VGetArrayPointer(ydot);
  speed_at(&d->speed, t, d->p);
  if (d->drive.on) out[d->n] = drive_at(d, yv, NULL);
  if (rhs_into(d, yv, out)) return -1;
  return all_finite(out, d->n + d->drive.on) ? 0 : 1; /* recoverable: CVODES retries smaller */
}

/* The driven Jacobian (n + 1)^2 (DrivenModel.rhs_jacobian): df/dx exact, d/dOmega_dot exact (f is
 * affine in it), d/dOmega by central differences, with Omega' 's own dependence on phi, phi_d, Omega. */
static int cv_jac_driven(ab_data *d, const double *y, double *a) {
  drive_t *v = &d->drive;
  ci n = d->n, ld = n + 1;
  double slope, rate = drive_at(d, y, &slope), om = y[n];
  d->jac.arg[0] = y;
  d->jac.arg[1] = d->p;
  if (fun_call(&d->jac) || rhs_into(d, y, v->f0)) return -1;
  memset(a, 0, (size_t)(ld * ld) * sizeof(double));
  for (ci j = 0; j < n; j++)
    for (ci k = d->jac.colind[0][j]; k < d->jac.colind[0][j + 1]; k++) a[d->jac.row[0][k] + j * ld] = d->jac.val[0][k];
  d->p[v->i_omega_dot] = rate + 1.0;
  if (rhs_into(d, y, v->f1)) return -1; /* f1 - f0 = df/dOmega_dot */
  double h = 1e-6 * (fabs(om) > 1.0 ? fabs(om) : 1.0);
  d->p[v->i_omega_dot] = rate;
  d->p[v->i_omega] = om + h;
  if (rhs_into(d, y, v->f2)) return -1;
  d->p[v->i_omega] = om - h;
  double *fm = a + n * ld; /* column n as scratch for f(Omega - h) */
  if (rhs_into(d, y, fm)) return -1;
  d->p[v->i_omega] = om;
  double dk = d->p[v->i_kt] / v->J_m, dc = d->p[v->i_ct] / v->J_m; /* d Omega' / d phi, d phi_d */
  ci jp = v->i_phi, jd = d->nq + v->i_phi;
  for (ci i = 0; i < n; i++) {
    double dod = v->f1[i] - v->f0[i];
    double dom = (v->f2[i] - fm[i]) / (2.0 * h);
    a[i + jp * ld] += dod * dk;
    a[i + jd * ld] += dod * dc;
    fm[i] = dom + dod * slope;
  }
  a[n + jp * ld] = dk;
  a[n + jd * ld] = dc;
  a[n + n * ld] = slope;
  return all_finite(a, ld * ld) ? 0 : 1;
}

/* df/dx at y into d->jac, evaluated only for a y other than the last one (the sensitivities' staggered
 * corrector asks at the same y in each of its iterations; cv_jac and cv_sens share the one cache) */
static int jacobian_at(ab_data *d, double t, const double *y) {
  if (d->jac_valid && (!d->speed.on || d->jac_t == t) && !memcmp(d->jac_at, y, (size_t)d->n * sizeof(double)))
    return 0;
  d->jac_valid = 0;
  speed_at(&d->speed, t, d->p);
  d->jac_t = t;
  d->jac.arg[0] = y;
  d->jac.arg[1] = d->p;
  if (fun_call(&d->jac)) return -1;
  memcpy(d->jac_at, y, (size_t)d->n * sizeof(double));
  d->jac_valid = 1;
  return 0;
}

static int cv_jac(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void *user, N_Vector t1, N_Vector t2,
                  N_Vector t3) {
  ab_data *d = user;
  (void)fy; (void)t1; (void)t2; (void)t3;
  if (d->drive.on) {
    speed_at(&d->speed, t, d->p);
    return cv_jac_driven(d, N_VGetArrayPointer(y), SUNDenseMatrix_Data(J));
  }
  if (jacobian_at(d, t, N_VGetArrayPointer(y))) return -1;
  double *a = SUNDenseMatrix_Data(J);
  ci n = d->n;
  memset(a, 0, (size_t)(n * n) * sizeof(double));
  for (ci j = 0; j < n; j++)
    for (ci k = d->jac.colind[0][j]; k < d->jac.colind[0][j + 1]; k++) a[d->jac.row[0][k] + j * n] = d->jac.val[0][k];
  return all_finite(d->jac.val[0], d->jac.nnz[0]) ? 0 : 1;
}

/* df/dx's pattern as runs of consecutive rows: run r of column j (run_ptr[j] <= r < run_ptr[j + 1])
 * covers rows run_row[r] .. + run_len[r] - 1, its values from val[run_at[r]] on, so that the products
 * below are contiguous loops the compiler vectorises (the explicit form's df/dx is [0, I; A, B]). */
static int jac_runs(ab_data *d) {
  ci n = d->n, nnz = d->jac.nnz[0];
  const ci *cp = d->jac.colind[0], *rv = d->jac.row[0];
  d->run_ptr = malloc((n + 1) * sizeof(ci));
  d->run_row = malloc((nnz + 1) * sizeof(ci));
  d->run_len = malloc((nnz + 1) * sizeof(ci));
  d->run_at = malloc((nnz + 1) * sizeof(ci));
  if (!d->run_ptr || !d->run_row || !d->run_len || !d->run_at) return -1;
  ci r = 0;
  for (ci j = 0; j < n; j++) {
    d->run_ptr[j] = r;
    for (ci k = cp[j]; k < cp[j + 1]; k++) {
      if (k > cp[j] && rv[k] == rv[k - 1] + 1) { d->run_len[r - 1]++; continue; }
      d->run_row[r] = rv[k];
      d->run_len[r] = 1;
      d->run_at[r] = k;
      r++;
    }
  }
  d->run_ptr[n] = r;
  return 0;
}

/* S_i' = (df/dx) S_i, df/dx at y (jacobian_at), products over the runs of its nonzeros. */
static int cv_sens(int ns, sunrealtype t, N_Vector y, N_Vector ydot, N_Vector *yS, N_Vector *ySdot, void *user,
                   N_Vector t1, N_Vector t2) {
  ab_data *d = user;
  (void)ydot; (void)t1; (void)t2;
  if (jacobian_at(d, t, N_VGetArrayPointer(y))) return -1;
  const double *v = d->jac.val[0];
  for (int i = 0; i < ns; i++) {
    const double *s = N_VGetArrayPointer(yS[i]);
    double *o = N_VGetArrayPointer(ySdot[i]);
    memset(o, 0, (size_t)d->n * sizeof(double));
    for (ci j = 0; j < d->n; j++) {
      double sj = s[j];
      if (sj == 0.0) continue;
      for (ci r = d->run_ptr[j]; r < d->run_ptr[j + 1]; r++) {
        double *oo = o + d->run_row[r];
        const double *vv = v + d->run_at[r];
        for (ci k = 0; k < d->run_len[r]; k++) oo[k] += vv[k] * sj;
      }
    }
  }
  return 0;
}

/* stats: [t reached, steps, f evaluations, Jacobians, linear setups, error-test failures,
 *         nonlinear iterations, nonlinear convergence failures, sensitivity f evaluations] */
int ab_cvodes(int n, int n_p, const double *p, const double *speed, const double *drive, int n_stops, const double *stops, void *f,
              void *f_work, void *f_sp, void *jac, void *jac_work, void *jac_sp,
              double t0, int n_grid, const double *grid, const double *x0, double rtol, const double *atol,
              int adams, int max_order, long max_steps, double max_step, int n_sens, int sens_in_error_test, const double *s0,
              double *x_out, double *s_out, double *stats, void *progress, char *msg, int msg_len) {
  ab_data d;
  memset(&d, 0, sizeof d);
  d.n = n;
  d.msg = msg;
  d.msg_len = msg_len;
  if (msg_len > 0) msg[0] = '\0';
  stats[0] = t0;
  int flag = -1000;
  ci ny = n; /* the integrator's state: x, or y = [x; Omega] with a drive */
  SUNContext ctx = NULL;
  N_Vector y = NULL, tol = NULL, *yS = NULL, *tolS = NULL;
  SUNMatrix A = NULL;
  SUNLinearSolver LS = NULL;
  SUNNonlinearSolver NLS = NULL, NLS_sens = NULL;
  void *mem = NULL;
  d.nq = n / 2;
  if (n <= 0 || n_grid < 1 || params_init(&d, p, n_p, speed) || drive_init(&d.drive, drive, n_p, d.nq) ||
      (drive && (speed || n_sens > 0 || adams)) || fun_init(&d.f, f, f_work, f_sp, 1) ||
      !dense_vector(&d.f, 0, n) ||
      fun_init(&d.jac, jac, jac_work, jac_sp, 1) || d.jac.nrow[0] != n || d.jac.ncol[0] != n ||
      !(d.jac_at = malloc((size_t)n * sizeof(double)))) {
    if (msg_len > 0) snprintf(msg, msg_len, "bad arguments (sizes or functions)");
    goto done;
  }
  ny = n + d.drive.on;
  if (context_new(&ctx, &d)) goto done;
  y = new_vector(ny, ctx);
  tol = new_vector(ny, ctx);
  if (!y || !tol) goto done;
  memcpy(N_VGetArrayPointer(y), x0, (size_t)ny * sizeof(double));
  memcpy(N_VGetArrayPointer(tol), atol, (size_t)ny * sizeof(double));
  mem = CVodeCreate(adams ? CV_ADAMS : CV_BDF, ctx);
  if (!mem) goto done;
  if ((flag = CVodeInit(mem, cv_rhs, t0, y)) ||
      (flag = CVodeSetUserData(mem, &d)) || (flag = CVodeSVtolerances(mem, rtol, tol)) ||
      (flag = CVodeSetMaxOrd(mem, max_order)) || (flag = CVodeSetMaxNumSteps(mem, max_steps)) ||
      (max_step > 0 && (flag = CVodeSetMaxStep(mem, max_step))))
    goto done;
  flag = -1000;
  if (adams) { /* Adams-Moulton with fixed-point iteration: no Jacobian, no linear solves */
    NLS = SUNNonlinSol_FixedPoint(y, 0, ctx);
    if (!NLS || (flag = CVodeSetNonlinearSolver(mem, NLS))) goto done;
  } else { /* BDF with Newton on the compiled Jacobian, dense LU */
    A = SUNDenseMatrix(ny, ny, ctx);
    LS = A ? dense_new(ny, ctx) : NULL;
    if (!LS || (flag = CVodeSetLinearSolver(mem, LS, A)) || (flag = CVodeSetJacFn(mem, cv_jac))) goto done;
  }
  if (n_sens > 0) {
    if (jac_runs(&d)) goto done;
    yS = N_VCloneVectorArray(n_sens, y);
    tolS = N_VCloneVectorArray(n_sens, y);
    if (!yS || !tolS) { flag = -1000; goto done; }
    for (int i = 0; i < n_sens; i++) {
      memcpy(N_VGetArrayPointer(yS[i]), s0 + (size_t)i * n, (size_t)n * sizeof(double));
      memcpy(N_VGetArrayPointer(tolS[i]), atol, (size_t)n * sizeof(double));
    }
    if ((flag = CVodeSensInit(mem, n_sens, CV_STAGGERED, cv_sens, yS)) ||
        (flag = CVodeSensSVtolerances(mem, rtol, tolS)) || (flag = CVodeSetSensErrCon(mem, sens_in_error_test ? SUNTRUE : SUNFALSE)))
      goto done;
    if (adams) {
      flag = -1000;
      NLS_sens = SUNNonlinSol_FixedPointSens(n_sens, y, 0, ctx);
      if (!NLS_sens || (flag = CVodeSetNonlinearSolverSensStg(mem, NLS_sens))) goto done;
    }
  }
  double last = wall_now();
  int next = first_stop(n_stops, stops, t0);
  sunrealtype t = t0;
  for (int k = 0; k < n_grid; k++) {
    for (; next < n_stops && stops[next] <= grid[k]; next++) { /* exactly at each break of the speed law */
      if ((flag = CVodeSetStopTime(mem, stops[next])) || (flag = CVode(mem, stops[next], y, &t, CV_NORMAL)) < 0 ||
          (flag = CVodeClearStopTime(mem))) {
        stats[0] = t;
        goto done;
      }
    }
    flag = t < grid[k] ? CVode(mem, grid[k], y, &t, CV_NORMAL) : 0; /* a grid point on a break: reached */
    stats[0] = t;
    if (flag < 0) goto done;
    memcpy(x_out + (size_t)k * ny, N_VGetArrayPointer(y), (size_t)ny * sizeof(double));
    if ((flag = tick((progress_t)progress, &last, t))) goto done;
  }
  if (n_sens > 0) {
    sunrealtype t;
    if ((flag = CVodeGetSens(mem, &t, yS))) goto done;
    for (int i = 0; i < n_sens; i++) memcpy(s_out + (size_t)i * n, N_VGetArrayPointer(yS[i]), (size_t)n * sizeof(double));
  }
  flag = 0;
done:
  d.msg_len = 0; /* the getters below must not overwrite the failure's message */
  if (mem) {
    long v[8] = {0};
    CVodeGetNumSteps(mem, &v[0]);
    CVodeGetNumRhsEvals(mem, &v[1]);
    if (!adams) { /* no linear solver with fixed-point iteration */
      CVodeGetNumJacEvals(mem, &v[2]);
      CVodeGetNumLinSolvSetups(mem, &v[3]);
    }
    CVodeGetNumErrTestFails(mem, &v[4]);
    CVodeGetNumNonlinSolvIters(mem, &v[5]);
    CVodeGetNumNonlinSolvConvFails(mem, &v[6]);
    if (n_sens > 0) CVodeGetSensNumRhsEvals(mem, &v[7]);
    for (int i = 0; i < 8; i++) stats[1 + i] = (double)v[i];
    CVodeFree(&mem);
  }
  if (yS) N_VDestroyVectorArray(yS, n_sens);
  if (tolS) N_VDestroyVectorArray(tolS, n_sens);
  if (LS) SUNLinSolFree(LS);
  if (NLS) SUNNonlinSolFree(NLS);
  if (NLS_sens) SUNNonlinSolFree(NLS_sens);
  if (A) SUNMatDestroy(A);
  if (y) N_VDestroy(y);
  if (tol) N_VDestroy(tol);
  if (ctx) SUNContext_Free(&ctx);
  fun_free(&d.f);
  fun_free(&d.jac);
  free(d.run_ptr); free(d.run_row); free(d.run_len); free(d.run_at); free(d.jac_at); free(d.p);
  drive_free(&d.drive);
  return flag;
}

/* ---- IDAS --------------------------------------------------------------------------------- */

static int ida_res(sunrealtype t, N_Vector yy, N_Vector yp, N_Vector rr, void *user) {
  ab_data *d = user;
  speed_at(&d->speed, t, d->p);
  ci nq = d->nq;
  double *y = N_VGetArrayPointer(yy), *v = N_VGetArrayPointer(yp), *r = N_VGetArrayPointer(rr);
  for (ci i = 0; i < nq; i++) r[i] = v[i] - y[nq + i];
  d->res.arg[0] = y;
  d->res.arg[1] = y + nq;
  d->res.arg[2] = v + nq;
  d->res.arg[3] = d->p;
  d->res.res[0] = r + nq;
  if (fun_call(&d->res)) return -1;
  return all_finite(r + nq, nq) ? 0 : 1;
}

/* dE/dq, dE/dq_d and M are N x N */
static int blocks_square(const ab_data *d) {
  ci nq = d->nq;
  return d->rjac.nrow[0] == nq && d->rjac.ncol[0] == nq && d->rjac.nrow[1] == nq && d->rjac.ncol[1] == nq &&
         d->mass.nrow[0] == nq && d->mass.ncol[0] == nq;
}

static void ida_data_free(ab_data *d) {
  fun_free(&d->res); /* a no-op when not initialised (zeroed) */
  fun_free(&d->rjac);
  fun_free(&d->mass);
  free(d->p);
}

/* IDAS's Jacobian call: the blocks dE/dq, dE/dq_d and M at (y, y'), and cj, for the reduced solver's
 * setup, which forms its own matrix from them (J is IDAS's placeholder, left alone). */
static int ida_jac(sunrealtype t, sunrealtype cj, N_Vector yy, N_Vector yp, N_Vector rr, SUNMatrix J, void *user,
                   N_Vector t1, N_Vector t2, N_Vector t3) {
  ab_data *d = user;
  (void)rr; (void)J; (void)t1; (void)t2; (void)t3;
  ci nq = d->nq;
  double *y = N_VGetArrayPointer(yy), *v = N_VGetArrayPointer(yp);
  speed_at(&d->speed, t, d->p);
  d->rjac.arg[0] = y;
  d->rjac.arg[1] = y + nq;
  d->rjac.arg[2] = v + nq;
  d->rjac.arg[3] = d->p;
  d->mass.arg[0] = y;
  d->mass.arg[1] = d->p;
  if (fun_call(&d->rjac) || fun_call(&d->mass)) return -1;
  d->cj = cj;
  return all_finite(d->rjac.val[0], d->rjac.nnz[0]) && all_finite(d->rjac.val[1], d->rjac.nnz[1]) &&
         all_finite(d->mass.val[0], d->mass.nnz[0]) ? 0 : 1;
}

/* ---- the reduced Newton solve ----------------------------------------------------------------
 * With F = [q' - q_d; E] the system [cj I, -I; A, B] [u; v] = [b1; b2], A = dE/dq, B = dE/dq_d + cj M,
 * is v = cj u - b1 with K u = b2 + B b1, K = A + cj B = dE/dq + cj dE/dq_d + cj^2 M: N x N where the
 * full matrix is 2N x 2N.  cj is the one of the last setup, the factored matrix's (IDAS rescales the
 * correction for a changed cj).  K has M's block-arrow pattern: each blade and ball couples to the
 * hub and itself only, so the setup factors each component's diagonal block, forms the hub's Schur
 * complement S = K_hh - sum_c K_hc K_cc^-1 K_ch and solves by block elimination: O(components) per
 * solve.  With the whole of q as the hub (one block, no components) this is a dense LU of K. */

/* K in blocks: K_hh (h x h), then per component c (size n_c): K_cc (n_c x n_c), K_ch (n_c x h),
 * K_hc (h x n_c), all column-major in vals; Z_c = K_cc^-1 K_ch; S the hub's Schur complement. */
typedef struct {
  ci h, n_comp, n_vals;
  ci *first, *size, *off;           /* per component: first coordinate, size, offset of K_cc in vals */
  double *vals, *Z, *S;
  ci *piv, *dst_q, *dst_qd, *dst_m; /* pivots (per component n_c, then the hub's h); source entry -> vals */
} arrow_t;

static void arrow_free(arrow_t *a) {
  if (!a) return;
  free(a->first); free(a->size); free(a->off); free(a->vals); free(a->Z); free(a->S);
  free(a->piv); free(a->dst_q); free(a->dst_qd); free(a->dst_m);
  free(a);
}

/* where entry (i, j) of K lives in vals, or -1 outside the block-arrow */
static ci arrow_slot(const arrow_t *a, const ci *comp, ci i, ci j) {
  ci h = a->h, ci_ = comp[i], cj_ = comp[j];
  if (ci_ < 0 && cj_ < 0) return i + j * h;
  if (ci_ >= 0 && cj_ >= 0 && ci_ != cj_) return -1;
  ci c = ci_ >= 0 ? ci_ : cj_, n = a->size[c], o = a->off[c];
  ci li = i - a->first[c], lj = j - a->first[c];
  if (ci_ >= 0 && cj_ >= 0) return o + li + lj * n;      /* K_cc */
  if (ci_ >= 0) return o + n * n + li + j * n;            /* K_ch */
  return o + n * n + n * h + i + lj * h;                  /* K_hc */
}

static int arrow_map(const arrow_t *a, const ci *comp, const ab_fun *f, int i, ci *dst) {
  for (ci j = 0; j < f->ncol[i]; j++)
    for (ci s = f->colind[i][j]; s < f->colind[i][j + 1]; s++)
      if ((dst[s] = arrow_slot(a, comp, f->row[i][s], j)) < 0) return -1;
  return 0;
}

static arrow_t *arrow_new(const ab_data *d) {
  ci nq = d->nq;
  if (d->n_blocks < 1 || !d->blocks) return NULL;
  arrow_t *a = calloc(1, sizeof *a);
  ci *comp = malloc((size_t)nq * sizeof(ci));
  if (!a || !comp) { free(comp); arrow_free(a); return NULL; }
  a->h = (ci)d->blocks[0];
  a->n_comp = d->n_blocks - 1;
  ci nc = a->n_comp > 0 ? a->n_comp : 1;
  a->first = malloc(nc * sizeof(ci));
  a->size = malloc(nc * sizeof(ci));
  a->off = malloc(nc * sizeof(ci));
  int ok = a->first && a->size && a->off && a->h >= 1 && a->h <= nq;
  ci at = a->h, nv = a->h * a->h, nz = 0, np = a->h;
  for (ci i = 0; ok && i < a->h; i++) comp[i] = -1;
  for (ci c = 0; ok && c < a->n_comp; c++) {
    ci n = (ci)d->blocks[c + 1];
    if (n < 1 || at + n > nq) { ok = 0; break; }
    a->first[c] = at;
    a->size[c] = n;
    a->off[c] = nv;
    for (ci i = at; i < at + n; i++) comp[i] = c;
    at += n;
    nv += n * n + 2 * n * a->h;
    nz += n * a->h;
    np += n;
  }
  ok = ok && at == nq;
  if (ok) {
    a->vals = malloc(nv * sizeof(double));
    a->Z = malloc((nz > 0 ? nz : 1) * sizeof(double));
    a->S = malloc(a->h * a->h * sizeof(double));
    a->piv = malloc(np * sizeof(ci));
    a->dst_q = malloc((d->rjac.nnz[0] + 1) * sizeof(ci));
    a->dst_qd = malloc((d->rjac.nnz[1] + 1) * sizeof(ci));
    a->dst_m = malloc((d->mass.nnz[0] + 1) * sizeof(ci));
    ok = a->vals && a->Z && a->S && a->piv && a->dst_q && a->dst_qd && a->dst_m &&
         !arrow_map(a, comp, &d->rjac, 0, a->dst_q) && !arrow_map(a, comp, &d->rjac, 1, a->dst_qd) &&
         !arrow_map(a, comp, &d->mass, 0, a->dst_m);
    a->n_vals = nv;
  }
  free(comp);
  if (!ok) { arrow_free(a); return NULL; }
  return a;
}

/* K from the blocks at cj, then the components' LU, Z and the hub's Schur complement; 1 if singular */
static int arrow_setup(arrow_t *a, const ab_data *d) {
  double cj = d->cj;
  memset(a->vals, 0, (size_t)a->n_vals * sizeof(double));
  for (ci s = 0; s < d->rjac.nnz[0]; s++) a->vals[a->dst_q[s]] += d->rjac.val[0][s];
  for (ci s = 0; s < d->rjac.nnz[1]; s++) a->vals[a->dst_qd[s]] += cj * d->rjac.val[1][s];
  for (ci s = 0; s < d->mass.nnz[0]; s++) a->vals[a->dst_m[s]] += cj * cj * d->mass.val[0][s];
  ci h = a->h, z = 0, pv = 0;
  memcpy(a->S, a->vals, (size_t)(h * h) * sizeof(double));
  for (ci c = 0; c < a->n_comp; c++) {
    ci n = a->size[c];
    double *Kcc = a->vals + a->off[c], *Kch = Kcc + n * n, *Khc = Kch + n * h, *Zc = a->Z + z;
    if (lu_factor(Kcc, n, a->piv + pv)) return 1;
    memcpy(Zc, Kch, (size_t)(n * h) * sizeof(double));
    for (ci j = 0; j < h; j++) lu_solve(Kcc, n, a->piv + pv, Zc + j * n);
    for (ci j = 0; j < h; j++)     /* S -= K_hc Z_c */
      for (ci k = 0; k < n; k++) {
        double zkj = Zc[k + j * n];
        for (ci i = 0; i < h; i++) a->S[i + j * h] -= Khc[i + k * h] * zkj;
      }
    z += n * h;
    pv += n;
  }
  return lu_factor(a->S, h, a->piv + pv);
}

/* r (N) := K^-1 r */
static void arrow_solve(arrow_t *a, double *r) {
  ci h = a->h, z = 0, pv = 0;
  for (ci c = 0; c < a->n_comp; c++) {
    ci n = a->size[c], f = a->first[c];
    const double *Kcc = a->vals + a->off[c], *Khc = Kcc + n * n + n * h;
    lu_solve(Kcc, n, a->piv + pv, r + f); /* y_c */
    for (ci k = 0; k < n; k++)
      for (ci i = 0; i < h; i++) r[i] -= Khc[i + k * h] * r[f + k];
    pv += n;
  }
  lu_solve(a->S, h, a->piv + pv, r); /* u_h (the hub's coordinates come first) */
  for (ci c = 0; c < a->n_comp; c++) {
    ci n = a->size[c], f = a->first[c];
    const double *Zc = a->Z + z;
    for (ci j = 0; j < h; j++)
      for (ci k = 0; k < n; k++) r[f + k] -= Zc[k + j * n] * r[j];
    z += n * h;
  }
}

/* The reduced solver as a SUNLinearSolver: IDAS calls setup after ida_jac, then solve. */
typedef struct {
  ab_data *d;
  arrow_t *arrow;
  N_Vector u;            /* N: the right side, then the solution */
} reduced_t;

static int reduced_setup(SUNLinearSolver S, SUNMatrix A) {
  (void)A;
  reduced_t *r = S->content;
  return arrow_setup(r->arrow, r->d) ? SUNLS_LUFACT_FAIL : SUN_SUCCESS;
}

static int reduced_solve(SUNLinearSolver S, SUNMatrix A, N_Vector x, N_Vector b, sunrealtype tol) {
  (void)A; (void)tol;
  reduced_t *r = S->content;
  ab_data *d = r->d;
  ci nq = d->nq;
  double cj = d->cj, *u = N_VGetArrayPointer(r->u);
  const double *b1 = N_VGetArrayPointer(b), *b2 = b1 + nq;
  memcpy(u, b2, (size_t)nq * sizeof(double));
  for (ci j = 0; j < nq; j++) { /* + (dE/dq_d + cj M) b1 */
    double bj = b1[j];
    for (ci s = d->rjac.colind[1][j]; s < d->rjac.colind[1][j + 1]; s++) u[d->rjac.row[1][s]] += d->rjac.val[1][s] * bj;
    for (ci s = d->mass.colind[0][j]; s < d->mass.colind[0][j + 1]; s++) u[d->mass.row[0][s]] += cj * d->mass.val[0][s] * bj;
  }
  arrow_solve(r->arrow, u);
  double *xv = N_VGetArrayPointer(x);
  for (ci i = 0; i < nq; i++) { xv[nq + i] = cj * u[i] - b1[i]; xv[i] = u[i]; } /* b1[i] read first (x may be b) */
  return SUN_SUCCESS;
}

static int reduced_free(SUNLinearSolver S) {
  if (!S) return SUN_SUCCESS;
  reduced_t *r = S->content;
  if (r) {
    arrow_free(r->arrow);
    if (r->u) N_VDestroy(r->u);
    free(r);
    S->content = NULL;
  }
  SUNLinSolFreeEmpty(S);
  return SUN_SUCCESS;
}

/* The reduced solver over d's blocks; NULL when K is not block-arrow over them (or out of memory). */
static SUNLinearSolver reduced_new(ab_data *d, SUNContext ctx) {
  SUNLinearSolver S = custom_solver(ctx, reduced_setup, reduced_solve, reduced_free);
  if (!S) return NULL;
  reduced_t *r = calloc(1, sizeof *r);
  S->content = r;
  if (!r) { reduced_free(S); return NULL; }
  r->d = d;
  r->u = new_vector(d->nq, ctx);
  if (!r->u || !(r->arrow = arrow_new(d))) { reduced_free(S); return NULL; }
  return S;
}

/* an IDAS call's data before its functions are read (ab_idas and the test entry points) */
static void ida_data_init(ab_data *d, int nq, int n_blocks, const long long *blocks) {
  memset(d, 0, sizeof *d);
  d->nq = nq;
  d->n = 2 * (ci)nq;
  d->n_blocks = n_blocks;
  d->blocks = blocks;
}

/* stats: as ab_cvodes (f evaluations are residual evaluations; the last entry 0) */
int ab_idas(int nq, int n_p, const double *p, const double *speed, int n_stops, const double *stops, void *res,
            void *res_work, void *res_sp, void *rjac, void *rjac_work,
            void *rjac_sp, void *mass, void *mass_work, void *mass_sp, double t0, int n_grid, const double *grid,
            const double *y0, const double *yp0, double rtol, const double *atol, int max_order, long max_steps,
            double max_step, int n_blocks, const long long *blocks, double *y_out, double *stats,
            void *progress, char *msg, int msg_len) {
  ab_data d;
  ida_data_init(&d, nq, n_blocks, blocks);
  d.msg = msg;
  d.msg_len = msg_len;
  if (msg_len > 0) msg[0] = '\0';
  stats[0] = t0;
  ci n = d.n;
  int flag = -1000;
  SUNContext ctx = NULL;
  N_Vector y = NULL, yp = NULL, tol = NULL;
  SUNMatrix A = NULL;
  SUNLinearSolver LS = NULL;
  void *mem = NULL;
  if (nq <= 0 || n_grid < 1 || params_init(&d, p, n_p, speed) || fun_init(&d.res, res, res_work, res_sp, 1) ||
      !dense_vector(&d.res, 0, nq) ||
      fun_init(&d.rjac, rjac, rjac_work, rjac_sp, 2) || fun_init(&d.mass, mass, mass_work, mass_sp, 1) ||
      !blocks_square(&d)) {
    if (msg_len > 0) snprintf(msg, msg_len, "bad arguments (sizes or functions)");
    goto done;
  }
  if (context_new(&ctx, &d)) goto done;
  y = new_vector(n, ctx);
  yp = new_vector(n, ctx);
  tol = new_vector(n, ctx);
  /* the reduced solver forms its own matrix: IDAS gets a placeholder it only zeroes */
  A = SUNSparseMatrix(n, n, 1, CSC_MAT, ctx);
  if (!y || !yp || !tol || !A) goto done;
  memcpy(N_VGetArrayPointer(y), y0, (size_t)n * sizeof(double));
  memcpy(N_VGetArrayPointer(yp), yp0, (size_t)n * sizeof(double));
  memcpy(N_VGetArrayPointer(tol), atol, (size_t)n * sizeof(double));
  LS = reduced_new(&d, ctx);
  mem = IDACreate(ctx);
  if (!LS || !mem) {
    if (!LS) {
      flag = NOT_ARROW;
      if (msg_len > 0) snprintf(msg, msg_len, "the Newton matrix is not block-arrow over the given components");
    }
    goto done;
  }
  if ((flag = IDAInit(mem, ida_res, t0, y, yp)) ||
      (flag = IDASetUserData(mem, &d)) || (flag = IDASVtolerances(mem, rtol, tol)) ||
      (flag = IDASetLinearSolver(mem, LS, A)) || (flag = IDASetJacFn(mem, ida_jac)) ||
      (flag = IDASetMaxOrd(mem, max_order)) || (flag = IDASetMaxNumSteps(mem, max_steps)) ||
      (max_step > 0 && (flag = IDASetMaxStep(mem, max_step))))
    goto done;
  double last = wall_now();
  int next = first_stop(n_stops, stops, t0);
  sunrealtype t = t0;
  for (int k = 0; k < n_grid; k++) {
    for (; next < n_stops && stops[next] <= grid[k]; next++) { /* exactly at each break of the speed law */
      if ((flag = IDASetStopTime(mem, stops[next])) || (flag = IDASolve(mem, stops[next], &t, y, yp, IDA_NORMAL)) < 0 ||
          (flag = IDAClearStopTime(mem))) {
        stats[0] = t;
        goto done;
      }
    }
    flag = t < grid[k] ? IDASolve(mem, grid[k], &t, y, yp, IDA_NORMAL) : 0; /* a grid point on a break: reached */
    stats[0] = t;
    if (flag < 0) goto done;
    memcpy(y_out + (size_t)k * n, N_VGetArrayPointer(y), (size_t)n * sizeof(double));
    if ((flag = tick((progress_t)progress, &last, t))) goto done;
  }
  flag = 0;
done:
  d.msg_len = 0; /* the getters below must not overwrite the failure's message */
  if (mem) {
    long v[8] = {0};
    IDAGetNumSteps(mem, &v[0]);
    IDAGetNumResEvals(mem, &v[1]);
    IDAGetNumJacEvals(mem, &v[2]);
    IDAGetNumLinSolvSetups(mem, &v[3]);
    IDAGetNumErrTestFails(mem, &v[4]);
    IDAGetNumNonlinSolvIters(mem, &v[5]);
    IDAGetNumNonlinSolvConvFails(mem, &v[6]);
    for (int i = 0; i < 8; i++) stats[1 + i] = (double)v[i];
    IDAFree(&mem);
  }
  if (LS) SUNLinSolFree(LS);
  if (A) SUNMatDestroy(A);
  if (y) N_VDestroy(y);
  if (yp) N_VDestroy(yp);
  if (tol) N_VDestroy(tol);
  if (ctx) SUNContext_Free(&ctx);
  ida_data_free(&d);
  return flag;
}

/* One Newton solve J x = b at (y, y', cj) as ab_idas makes it, over the given blocks: for tests of the
 * solver against a dense solve of the 2N x 2N matrix. */
int ab_idas_newton_solve(int nq, int n_p, const double *p, void *rjac, void *rjac_work, void *rjac_sp, void *mass, void *mass_work,
                         void *mass_sp, const double *y0, const double *yp0, double cj, int n_blocks,
                         const long long *blocks, const double *b, double *x_out) {
  ab_data d;
  ida_data_init(&d, nq, n_blocks, blocks);
  int flag = -1000;
  SUNContext ctx = NULL;
  SUNLinearSolver LS = NULL;
  N_Vector y = NULL, yp = NULL, bv = NULL, x = NULL;
  if (nq <= 0 || params_init(&d, p, n_p, NULL) || fun_init(&d.rjac, rjac, rjac_work, rjac_sp, 2) ||
      fun_init(&d.mass, mass, mass_work, mass_sp, 1) || !blocks_square(&d) || context_new(&ctx, NULL))
    goto done;
  y = new_vector(d.n, ctx);
  yp = new_vector(d.n, ctx);
  bv = new_vector(d.n, ctx);
  x = new_vector(d.n, ctx);
  if (!y || !yp || !bv || !x) goto done;
  memcpy(N_VGetArrayPointer(y), y0, (size_t)d.n * sizeof(double));
  memcpy(N_VGetArrayPointer(yp), yp0, (size_t)d.n * sizeof(double));
  memcpy(N_VGetArrayPointer(bv), b, (size_t)d.n * sizeof(double));
  LS = reduced_new(&d, ctx);
  if (!LS) { flag = NOT_ARROW; goto done; }
  if ((flag = ida_jac(0.0, cj, y, yp, NULL, NULL, &d, NULL, NULL, NULL)) || (flag = SUNLinSolInitialize(LS)) ||
      (flag = SUNLinSolSetup(LS, NULL)) || (flag = SUNLinSolSolve(LS, NULL, x, bv, 0.0)))
    goto done;
  memcpy(x_out, N_VGetArrayPointer(x), (size_t)d.n * sizeof(double));
  flag = 0;
done:
  if (LS) SUNLinSolFree(LS);
  if (y) N_VDestroy(y);
  if (yp) N_VDestroy(yp);
  if (bv) N_VDestroy(bv);
  if (x) N_VDestroy(x);
  if (ctx) SUNContext_Free(&ctx);
  ida_data_free(&d);
  return flag;
}

/* ---- the patterned states' rays (equilibrium.pattern_states, _elastic_at) -----------------------
 * Along one ray of hub positions q_hub = amps[j] e, j = 0 .. n_amps - 1 in the given order, the balls
 * held at ball_angles and every other coordinate at q_base: Newton on the elastic rows (twist and
 * blades) of the static residual r(q, p), warm-started from the previous point (z0 first), with row-
 * scaled steps, as equilibrium._elastic_at: converged when max |r_i / s_i| < 1e-11 (s_i the largest
 * |J_ik| of row i over the elastic columns), at most max_it steps, then accepted below 1e-9.  Writes
 * z (n_rows) and the hub rows of r into Z_out and F_out per point; returns the number of points done
 * (it stops at the first that does not converge), or -1000 for bad arguments. */
typedef struct {
  ab_fun res, jac;
  ci nq, ne;
  const long long *rows;
  ci *pos;          /* nq: the coordinate's position among the rows, or -1 */
  double *q, *J, *r, *s, *dz;
  ci *piv;
} ray_t;

static void ray_free(ray_t *w) {
  fun_free(&w->res);
  fun_free(&w->jac);
  free(w->pos); free(w->q); free(w->J); free(w->r); free(w->s); free(w->dz); free(w->piv);
}

/* r(q) and the elastic block of dr/dq into w (row scales s); 0, or 1 if not finite, -1 on failure */
static int ray_eval(ray_t *w, const double *p, int with_jacobian) {
  w->res.arg[0] = w->q;
  w->res.arg[1] = p;
  if (fun_call(&w->res)) return -1;
  if (!with_jacobian) return 0;
  w->jac.arg[0] = w->q;
  w->jac.arg[1] = p;
  if (fun_call(&w->jac)) return -1;
  ci ne = w->ne;
  memset(w->J, 0, (size_t)(ne * ne) * sizeof(double));
  for (ci j = 0; j < w->nq; j++) {
    ci cj = w->pos[j];
    if (cj < 0) continue;
    for (ci k = w->jac.colind[0][j]; k < w->jac.colind[0][j + 1]; k++) {
      ci ri = w->pos[w->jac.row[0][k]];
      if (ri >= 0) w->J[ri + cj * ne] = w->jac.val[0][k];
    }
  }
  for (ci i = 0; i < ne; i++) {
    double m = 0.0;
    for (ci j = 0; j < ne; j++) m = fabs(w->J[i + j * ne]) > m ? fabs(w->J[i + j * ne]) : m;
    w->s[i] = m == 0.0 ? 1.0 : m;
  }
  const double *r = w->res.val[0];
  for (ci i = 0; i < ne; i++) if (!isfinite(r[w->rows[i]])) return 1;
  return all_finite(w->J, ne * ne) ? 0 : 1;
}

static double ray_scaled_norm(const ray_t *w) {
  double m = 0.0;
  for (ci i = 0; i < w->ne; i++) {
    double v = fabs(w->res.val[0][w->rows[i]] / w->s[i]);
    m = v > m ? v : m;
  }
  return m;
}

/* Newton at the current q's hub and balls from z (in place); 1 if converged */
static int ray_newton(ray_t *w, const double *p, double *z, int max_it) {
  ci ne = w->ne;
  for (int it = 0; it < max_it; it++) {
    for (ci i = 0; i < ne; i++) w->q[w->rows[i]] = z[i];
    int e = ray_eval(w, p, 1);
    if (e) return 0;
    if (ray_scaled_norm(w) < 1e-11) return 1;
    for (ci i = 0; i < ne; i++) { /* (J / s) dz = r / s */
      w->dz[i] = w->res.val[0][w->rows[i]] / w->s[i];
      for (ci j = 0; j < ne; j++) w->J[i + j * ne] /= w->s[i];
    }
    if (lu_factor(w->J, ne, w->piv)) return 0;
    lu_solve(w->J, ne, w->piv, w->dz);
    for (ci i = 0; i < ne; i++) z[i] -= w->dz[i];
  }
  for (ci i = 0; i < ne; i++) w->q[w->rows[i]] = z[i];
  if (ray_eval(w, p, 0)) return 0; /* the scales of the last step, as _elastic_at */
  for (ci i = 0; i < ne; i++) if (!isfinite(w->res.val[0][w->rows[i]])) return 0;
  return ray_scaled_norm(w) < 1e-9;
}

int ab_elastic_ray(int nq, const double *p, void *res, void *res_work, void *res_sp, void *jac, void *jac_work,
                   void *jac_sp, const double *q_base, int n_rows, const long long *rows, int n_hub, const long long *hub,
                   int n_balls, const long long *balls, const double *ball_angles, const double *e, int n_amps,
                   const double *amps, const double *z0, int max_it, double *Z_out, double *F_out) {
  ray_t w;
  memset(&w, 0, sizeof w);
  w.nq = nq;
  w.ne = n_rows;
  w.rows = rows;
  int done = -1000;
  if (nq < 1 || n_rows < 1 || n_rows > nq || fun_init(&w.res, res, res_work, res_sp, 1) || !dense_vector(&w.res, 0, nq) ||
      fun_init(&w.jac, jac, jac_work, jac_sp, 1) || w.jac.nrow[0] != nq || w.jac.ncol[0] != nq)
    goto out;
  w.pos = malloc((size_t)nq * sizeof(ci));
  w.q = malloc((size_t)nq * sizeof(double));
  w.J = malloc((size_t)(n_rows * n_rows) * sizeof(double));
  w.r = malloc((size_t)n_rows * sizeof(double));
  w.s = malloc((size_t)n_rows * sizeof(double));
  w.dz = malloc((size_t)n_rows * sizeof(double));
  w.piv = malloc((size_t)n_rows * sizeof(ci));
  if (!w.pos || !w.q || !w.J || !w.r || !w.s || !w.dz || !w.piv) goto out;
  for (ci i = 0; i < nq; i++) w.pos[i] = -1;
  for (int i = 0; i < n_rows; i++) {
    if (rows[i] < 0 || rows[i] >= nq) goto out;
    w.pos[rows[i]] = i;
  }
  for (int i = 0; i < n_hub; i++) if (hub[i] < 0 || hub[i] >= nq) goto out;
  for (int i = 0; i < n_balls; i++) if (balls[i] < 0 || balls[i] >= nq) goto out;
  double *z = w.r; /* the warm start, carried along the ray */
  memcpy(z, z0, (size_t)n_rows * sizeof(double));
  done = 0;
  for (int j = 0; j < n_amps; j++) {
    memcpy(w.q, q_base, (size_t)nq * sizeof(double));
    for (int i = 0; i < n_hub; i++) w.q[hub[i]] = amps[j] * e[i];
    for (int i = 0; i < n_balls; i++) w.q[balls[i]] = ball_angles[i];
    if (!ray_newton(&w, p, z, max_it)) break;
    memcpy(Z_out + (size_t)j * n_rows, z, (size_t)n_rows * sizeof(double));
    w.res.arg[0] = w.q; /* q holds z: the residual there */
    w.res.arg[1] = p;
    if (fun_call(&w.res)) break;
    for (int i = 0; i < n_hub; i++) F_out[(size_t)j * n_hub + i] = w.res.val[0][hub[i]];
    done = j + 1;
  }
out:
  ray_free(&w);
  return done;
}

/* ---- outputs on the grid ------------------------------------------------------------------- */

/* Each output of fn(x, p) at each of the n_points states xs (row-major, n each), densely, output
 * after output: out holds n_points x (nrow x ncol) values of output 0, then of output 1, ... */
int ab_outputs(int n, int n_points, const double *xs, const double *p, void *fn, void *work, void *sp, int n_out,
               double *out, long out_len) {
  ab_fun f;
  memset(&f, 0, sizeof f);
  if (n_out < 1 || n_out > 3 || fun_init(&f, fn, work, sp, n_out)) { fun_free(&f); return -1000; }
  int flag = 0;
  double *o = out;
  ci offset[3] = {0}, total = 0;
  for (int i = 0; i < n_out; i++) total += (ci)n_points * f.nrow[i] * f.ncol[i];
  if (total != out_len) { fun_free(&f); return -1000; } /* the caller's buffer is not this function's outputs */
  for (int i = 1; i < n_out; i++) offset[i] = offset[i - 1] + (ci)n_points * f.nrow[i - 1] * f.ncol[i - 1];
  f.arg[1] = p;
  for (int k = 0; k < n_points && !flag; k++) {
    f.arg[0] = xs + (size_t)k * n;
    if (fun_call(&f)) { flag = -1; break; }
    for (int i = 0; i < n_out; i++) {
      ci nr = f.nrow[i], size = nr * f.ncol[i];
      double *dst = o + offset[i] + (ci)k * size;
      memset(dst, 0, (size_t)size * sizeof(double));
      for (ci j = 0; j < f.ncol[i]; j++)
        for (ci s = f.colind[i][j]; s < f.colind[i][j + 1]; s++) dst[f.row[i][s] + j * nr] = f.val[i][s];
    }
  }
  fun_free(&f);
  return flag;
}

/* The CVODES dense solve on the column-major n x n a for the right side b: x_out, and *reduced = 1
 * when it took the first-order form's N x N path.  For tests; returns 0, or a SUNLS flag. */
int ab_dense_solve(int n, const double *a, const double *b, double *x_out, int *reduced) {
  SUNContext ctx = NULL;
  if (n < 1 || context_new(&ctx, NULL)) return -1;
  SUNMatrix A = SUNDenseMatrix(n, n, ctx);
  N_Vector x = new_vector(n, ctx), bv = new_vector(n, ctx);
  SUNLinearSolver LS = dense_new(n, ctx);
  int flag = -1;
  if (A && x && bv && LS) {
    memcpy(SUNDenseMatrix_Data(A), a, (size_t)n * n * sizeof(double));
    memcpy(N_VGetArrayPointer(bv), b, (size_t)n * sizeof(double));
    if (!(flag = SUNLinSolSetup(LS, A)) && !(flag = SUNLinSolSolve(LS, A, x, bv, 0.0))) {
      memcpy(x_out, N_VGetArrayPointer(x), (size_t)n * sizeof(double));
      *reduced = ((dense_t *)LS->content)->h > 0;
    }
  }
  if (LS) SUNLinSolFree(LS);
  if (A) SUNMatDestroy(A);
  if (x) N_VDestroy(x);
  if (bv) N_VDestroy(bv);
  SUNContext_Free(&ctx);
  return flag;
}
