/* The compiled kernels of the controller, ahead of time: plain C on float64/int64 buffers.
 *
 * One cycle (eqs 32-34, 39, 33), the pseudoinverse update (J-hat of eq 5 from the DH frames, w,
 * beta of eq 38, G-hat of eq 37 by Cholesky), the event trigger's estimate, and rakc sim's whole
 * periodic run with the full diagnostics of every cycle (||H||_2 of eq 10, det J, lambda_max(K),
 * the bound q/k of eqs 20, 30). The numpy controller (rakcd.core.controller.adaptive) is the
 * reference: each loop here is written in the order of operations of the reference's loops, so
 * results agree to 1e-9 (the tests hold them to it). Built with -ffp-contract=off: no fused
 * multiply-add, the same rounding as the plain expressions.
 *
 * Arrays come in through the buffer protocol, C-contiguous, float64 ("d") or int64; every shape
 * and index is checked against the others before any work, and a mismatch raises ValueError
 * naming the argument (never a write out of bounds). The Python-side layout of a posture stack is
 * rakcd.compiled.backend.Plan; the integer codes are rakcd.compiled.codes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* rakcd.core.lie: the branch threshold of the equivalent axis (eqs 55-57) and the series bound
 * (exported as EPS and SERIES_BELOW, held equal by tests/unit/test_kernels_args.py) */
#define LIE_EPS 1e-6
#define SERIES_BELOW 1e-4

/* rakcd.compiled.codes (exported, and held equal by tests/unit/test_kernels_args.py) */
#define TASK_POSITION 0
#define TASK_ORIENTATION 1
#define TASK_HEIGHT 2
#define TASK_JOINT 3
#define CRIT_NONE 0
#define CRIT_JOINT_LIMITS 1
#define CRIT_MINIMAL_MOTION 2
#define UPDATE_MANIPULABILITY 0
#define UPDATE_NONE 1
#define UPDATE_JACOBIAN_ONLY 2

/* the whole run's Jacobi sweeps: stop below TOL relative off-diagonal size, or after MAX_SWEEPS */
#define JACOBI_TOL 1e-15
#define JACOBI_MAX_SWEEPS 50

/* Python's min and max on floats (the first argument wins a tie or a NaN comparison) */
static inline double pmax(double a, double b) { return b > a ? b : a; }
static inline double pmin(double a, double b) { return b < a ? b : a; }

/* ------------------------------------------------------------------ the posture stack */

typedef struct {
    const double *a, *ca, *sa, *d, *off;   /* DH: a, cos alpha, sin alpha, d, theta offset (nf each) */
    Py_ssize_t nf;                          /* frames */
    double *Rs, *os;                        /* scratch: frame k's rotation Rs[9k..], origin os[3k..] */
    const int64_t *ttype, *tframe, *trow, *tjoint, *tmode;
    const double *toff;                     /* (k, 3) point offsets in their frame */
    Py_ssize_t k;                           /* tasks */
    Py_ssize_t end_frame;
    Py_ssize_t m, n;                        /* posture rows, joints */
} chain_t;

#define R_(c, f, i, j) ((c)->Rs[9 * (f) + 3 * (i) + (j)])
#define O_(c, f, i) ((c)->os[3 * (f) + (i)])

/* eqs 55-57: the equivalent axis phi = theta k of R (3 x 3, row-major) into out[0..2]; the branches
 * of rakcd.core.lie.equivalent_axis */
static void equivalent_axis(const double *R, double *out)
{
    double r11 = R[0], r12 = R[1], r13 = R[2];
    double r21 = R[3], r22 = R[4], r23 = R[5];
    double r31 = R[6], r32 = R[7], r33 = R[8];
    double c = 0.5 * (r11 + r22 + r33 - 1.0);
    c = pmin(1.0, pmax(-1.0, c));
    double theta = acos(c);
    if (theta <= M_PI - LIE_EPS) {
        double omega = theta <= LIE_EPS ? 0.5 : theta / (2.0 * sin(theta));
        out[0] = omega * (r32 - r23);
        out[1] = omega * (r13 - r31);
        out[2] = omega * (r21 - r12);
        return;
    }
    double u1 = sqrt(pmax(0.0, (r11 + 1.0) / 2.0));
    double u2 = sqrt(pmax(0.0, (r22 + 1.0) / 2.0));
    double u3 = sqrt(pmax(0.0, (r33 + 1.0) / 2.0));
    double k1, k2, k3;
    if (fabs(u1) > LIE_EPS) {
        k1 = u1; k2 = r12 / (2 * u1); k3 = r13 / (2 * u1);
    } else if (fabs(u2) > LIE_EPS) {
        k1 = r21 / (2 * u2); k2 = u2; k3 = r23 / (2 * u2);
    } else {
        k1 = r31 / (2 * u3); k2 = r32 / (2 * u3); k3 = u3;
    }
    out[0] = theta * k1;
    out[1] = theta * k2;
    out[2] = theta * k3;
}

/* frames 0..nf of a standard DH chain at joints q: R_k+1 = R_k Rz(theta) Rx(alpha), o_k+1 = o_k + R_k p */
static void fk(const double *q, chain_t *c)
{
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++)
            R_(c, 0, i, j) = i == j ? 1.0 : 0.0;
        O_(c, 0, i) = 0.0;
    }
    for (Py_ssize_t k = 0; k < c->nf; k++) {
        double th = q[k] + c->off[k];
        double ct = cos(th), st = sin(th);
        double c_a = c->ca[k], s_a = c->sa[k];
        double m00 = ct, m01 = -st * c_a, m02 = st * s_a;
        double m10 = st, m11 = ct * c_a, m12 = -ct * s_a;
        double m20 = 0.0, m21 = s_a, m22 = c_a;
        double px = c->a[k] * ct, py = c->a[k] * st, pz = c->d[k];
        for (int i = 0; i < 3; i++) {
            double r0 = R_(c, k, i, 0), r1 = R_(c, k, i, 1), r2 = R_(c, k, i, 2);
            O_(c, k + 1, i) = O_(c, k, i) + r0 * px + r1 * py + r2 * pz;
            R_(c, k + 1, i, 0) = r0 * m00 + r1 * m10 + r2 * m20;
            R_(c, k + 1, i, 1) = r0 * m01 + r1 * m11 + r2 * m21;
            R_(c, k + 1, i, 2) = r0 * m02 + r1 * m12 + r2 * m22;
        }
    }
}

/* the task point of task t (frame origin + R offset), component i */
static inline double task_point(const chain_t *c, Py_ssize_t t, int i)
{
    Py_ssize_t f = c->tframe[t];
    const double *o = c->toff + 3 * t;
    return O_(c, f, i) + R_(c, f, i, 0) * o[0] + R_(c, f, i, 1) * o[1] + R_(c, f, i, 2) * o[2];
}

/* X = f(q) of the posture stack into x (m) */
static void posture(const double *q, chain_t *c, double *x)
{
    fk(q, c);
    for (Py_ssize_t t = 0; t < c->k; t++) {
        Py_ssize_t r = c->trow[t];
        int64_t kind = c->ttype[t];
        if (kind == TASK_JOINT) {
            x[r] = q[c->tjoint[t]];
        } else if (kind == TASK_ORIENTATION) {
            equivalent_axis(&R_(c, c->end_frame, 0, 0), x + r);
        } else {
            double px = task_point(c, t, 0), py = task_point(c, t, 1), pz = task_point(c, t, 2);
            if (kind == TASK_POSITION) {
                x[r] = px;
                x[r + 1] = py;
                x[r + 2] = pz;
            } else {
                x[r] = pz;
            }
        }
    }
}

/* one cycle (eqs 32, 12, 34/39, 33) into x, e, k, z, omega, theta_next; returns ||K||_F */
typedef struct {
    const double *q_x, *theta, *xd, *xd_dot;
    int first, baseline;
    double baseline_k;
    double *k_i;
    const double *kp, *e_prev;
    double c1, c2;
    const double *g, *j_hat;
    int64_t ctype;
    const double *cvec1, *cvec2;
    double gamma_eff;
    const double *omega_prev;
    double dt;
    double *x, *e, *k, *z, *omega, *theta_next;
} cycle_t;

static double cycle_core(chain_t *c, const cycle_t *a)
{
    Py_ssize_t m = c->m, n = c->n;
    posture(a->q_x, c, a->x);
    for (Py_ssize_t r = 0; r < m; r++)
        a->e[r] = a->xd[r] - a->x[r];
    double kf = 0.0;
    for (Py_ssize_t r = 0; r < m; r++) {
        for (Py_ssize_t cc = 0; cc < m; cc++) {
            double v;
            if (a->baseline) {
                v = r == cc ? a->baseline_k : 0.0;
            } else {
                if (!a->first)   /* eq 32 */
                    a->k_i[r * m + cc] = a->c1 * a->k_i[r * m + cc]
                                         + a->c2 * (a->e[r] * a->e[cc] + a->e_prev[r] * a->e_prev[cc]);
                v = a->kp[r * m + cc] + a->k_i[r * m + cc];   /* eq 12 */
            }
            a->k[r * m + cc] = v;
            kf += v * v;
        }
    }
    for (Py_ssize_t j = 0; j < n; j++) {   /* Z at theta: the criterion's gradient */
        if (a->ctype == CRIT_JOINT_LIMITS) {
            double dj = (a->theta[j] - a->cvec1[j]) / a->cvec2[j];
            a->z[j] = -6.0 * pow(dj, 5.0) / a->cvec2[j];
        } else if (a->ctype == CRIT_MINIMAL_MOTION) {
            a->z[j] = a->cvec1[j] - a->theta[j];
        } else {
            a->z[j] = 0.0;
        }
    }
    for (Py_ssize_t j = 0; j < n; j++)
        a->omega[j] = 0.0;
    for (Py_ssize_t r = 0; r < m; r++) {   /* Omega = G-hat (dXd + K E - gamma J-hat z) + gamma z (eq 34) */
        double u = a->xd_dot[r];
        for (Py_ssize_t cc = 0; cc < m; cc++)
            u += a->k[r * m + cc] * a->e[cc];
        double jz = 0.0;
        if (a->gamma_eff != 0.0)
            for (Py_ssize_t j = 0; j < n; j++)
                jz += a->j_hat[r * n + j] * a->z[j];
        for (Py_ssize_t j = 0; j < n; j++)
            a->omega[j] += a->g[j * m + r] * (u - a->gamma_eff * jz);
    }
    if (a->gamma_eff != 0.0)
        for (Py_ssize_t j = 0; j < n; j++)
            a->omega[j] += a->gamma_eff * a->z[j];
    for (Py_ssize_t j = 0; j < n; j++)     /* eq 33 */
        a->theta_next[j] = a->theta[j] + 0.5 * a->dt * (a->omega[j] + a->omega_prev[j]);
    return sqrt(kf);
}

/* L L^T = A + shift I (lower L, m x m); 0 if not positive definite */
static int cholesky(const double *A, double *L, Py_ssize_t m, double shift)
{
    for (Py_ssize_t r = 0; r < m; r++) {
        for (Py_ssize_t cc = 0; cc <= r; cc++) {
            double s = A[r * m + cc] + (r == cc ? shift : 0.0);
            for (Py_ssize_t k = 0; k < cc; k++)
                s -= L[r * m + k] * L[cc * m + k];
            if (r == cc) {
                if (!(s > 0.0))
                    return 0;
                L[r * m + r] = sqrt(s);
            } else {
                L[r * m + cc] = s / L[cc * m + cc];
            }
        }
        for (Py_ssize_t cc = r + 1; cc < m; cc++)
            L[r * m + cc] = 0.0;
    }
    return 1;
}

/* J = dX/dq (eq 5) of the posture stack at q into jac (m x n) */
static void jacobian_core(const double *q, chain_t *c, double *jac)
{
    Py_ssize_t m = c->m, n = c->n;
    fk(q, c);
    for (Py_ssize_t i = 0; i < m * n; i++)
        jac[i] = 0.0;
    for (Py_ssize_t t = 0; t < c->k; t++) {
        Py_ssize_t r = c->trow[t];
        int64_t kind = c->ttype[t];
        if (kind == TASK_JOINT) {
            jac[r * n + c->tjoint[t]] = 1.0;
        } else if (kind == TASK_ORIENTATION) {
            Py_ssize_t ne = c->end_frame < n ? c->end_frame : n;
            if (c->tmode[t] == 0) {     /* exact: L(phi) J_w (rakcd.core.lie.rotvec_rate_matrix) */
                double phi[3], S[9], L[9];
                equivalent_axis(&R_(c, c->end_frame, 0, 0), phi);
                double t2 = phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2];
                double th = sqrt(t2);
                double coef;
                if (th < SERIES_BELOW)  /* rakcd.core.lie.rotvec_rate_coef */
                    coef = 1.0 / 12.0 + t2 / 720.0;
                else
                    coef = 1.0 / t2 - cos(0.5 * th) / (2.0 * th * sin(0.5 * th));
                S[0] = 0.0; S[4] = 0.0; S[8] = 0.0;
                S[1] = -phi[2]; S[2] = phi[1]; S[5] = -phi[0];
                S[3] = phi[2]; S[6] = -phi[1]; S[7] = phi[0];
                for (int i = 0; i < 3; i++)
                    for (int cc = 0; cc < 3; cc++) {
                        double s2 = S[3 * i] * S[cc] + S[3 * i + 1] * S[3 + cc] + S[3 * i + 2] * S[6 + cc];
                        L[3 * i + cc] = (i == cc ? 1.0 : 0.0) - 0.5 * S[3 * i + cc] + coef * s2;
                    }
                for (Py_ssize_t j = 0; j < ne; j++)
                    for (int i = 0; i < 3; i++)
                        jac[(r + i) * n + j] = L[3 * i] * R_(c, j, 0, 2) + L[3 * i + 1] * R_(c, j, 1, 2)
                                               + L[3 * i + 2] * R_(c, j, 2, 2);
            } else {                    /* geometric: the joint axes */
                for (Py_ssize_t j = 0; j < ne; j++)
                    for (int i = 0; i < 3; i++)
                        jac[(r + i) * n + j] = R_(c, j, i, 2);
            }
        } else {
            Py_ssize_t f = c->tframe[t];
            double p[3];
            for (int i = 0; i < 3; i++)
                p[i] = task_point(c, t, i);
            Py_ssize_t nj = f < n ? f : n;
            for (Py_ssize_t j = 0; j < nj; j++) {
                double ax = R_(c, j, 0, 2), ay = R_(c, j, 1, 2), az = R_(c, j, 2, 2);
                double dx = p[0] - O_(c, j, 0), dy = p[1] - O_(c, j, 1), dz = p[2] - O_(c, j, 2);
                if (kind == TASK_POSITION) {
                    jac[r * n + j] = ay * dz - az * dy;
                    jac[(r + 1) * n + j] = az * dx - ax * dz;
                    jac[(r + 2) * n + j] = ax * dy - ay * dx;
                } else {
                    jac[r * n + j] = ax * dy - ay * dx;
                }
            }
        }
    }
}

/* out = a a^T, a (m x k) read at a[r * rs + j * cs] (a transposed view: swap the strides) */
static void gram_core(const double *a, Py_ssize_t rs, Py_ssize_t cs, Py_ssize_t m, Py_ssize_t k, double *out)
{
    for (Py_ssize_t r = 0; r < m; r++)
        for (Py_ssize_t c = 0; c <= r; c++) {
            double s = 0.0;
            for (Py_ssize_t j = 0; j < k; j++)
                s += a[r * rs + j * cs] * a[c * rs + j * cs];
            out[r * m + c] = s;
            out[c * m + r] = s;
        }
}

/* the pseudoinverse update (eqs 37, 38) at q into jac (m x n) and g (n x m); scratch (3 m m + m n
 * doubles). Sets w, beta; returns 0 when J J^T + beta I is not positive definite (g not written). */
static int update_core(const double *q, chain_t *c, int64_t damping, double beta0, double w0,
                       double *jac, double *g, double *scratch, double *w_out, double *beta_out)
{
    Py_ssize_t m = c->m, n = c->n;
    double *A = scratch, *L = scratch + m * m, *X = scratch + 2 * m * m;
    jacobian_core(q, c, jac);
    gram_core(jac, n, 1, m, n, A);
    double w = 0.0;
    if (cholesky(A, L, m, 0.0)) {            /* w = sqrt(det(J J^T)) = prod L_ii */
        w = 1.0;
        for (Py_ssize_t r = 0; r < m; r++)
            w *= L[r * m + r];
    }
    *w_out = w;
    *beta_out = 0.0;
    if (damping == UPDATE_JACOBIAN_ONLY)
        return 1;
    double beta = 0.0;
    if (damping == UPDATE_MANIPULABILITY && w < w0) {   /* eq 38 */
        double f = 1.0 - w / w0;
        beta = beta0 * (f * f);
    }
    *beta_out = beta;
    if ((beta != 0.0 || w == 0.0) && !cholesky(A, L, m, beta))
        return 0;
    memcpy(X, jac, sizeof(double) * m * n);   /* (J J^T + beta I) X = J; G-hat = X^T (eq 37) */
    for (Py_ssize_t r = 0; r < m; r++) {
        for (Py_ssize_t k = 0; k < r; k++) {
            double l = L[r * m + k];
            for (Py_ssize_t j = 0; j < n; j++)
                X[r * n + j] -= l * X[k * n + j];
        }
        for (Py_ssize_t j = 0; j < n; j++)
            X[r * n + j] /= L[r * m + r];
    }
    for (Py_ssize_t r = m - 1; r >= 0; r--) {
        for (Py_ssize_t k = r + 1; k < m; k++) {
            double l = L[k * m + r];
            for (Py_ssize_t j = 0; j < n; j++)
                X[r * n + j] -= l * X[k * n + j];
        }
        for (Py_ssize_t j = 0; j < n; j++)
            X[r * n + j] /= L[r * m + r];
    }
    for (Py_ssize_t j = 0; j < n; j++)
        for (Py_ssize_t r = 0; r < m; r++)
            g[j * m + r] = X[r * n + j];
    return 1;
}

/* the event trigger's estimate (rakcd.core.controller.trigger.observe), then x_prev, q_prev <- x, q */
static double observe_core(const double *x, double *x_prev, const double *q, double *q_prev,
                           const double *j_hat, const double *inv_scale, Py_ssize_t m, Py_ssize_t n)
{
    double worst = 0.0;
    for (Py_ssize_t r = 0; r < m; r++) {
        double s = x[r] - x_prev[r];
        for (Py_ssize_t j = 0; j < n; j++)
            s -= j_hat[r * n + j] * (q[j] - q_prev[j]);
        double v = fabs(s) * inv_scale[r];
        if (v > worst)
            worst = v;
    }
    for (Py_ssize_t r = 0; r < m; r++)
        x_prev[r] = x[r];
    for (Py_ssize_t j = 0; j < n; j++)
        q_prev[j] = q[j];
    return worst;
}

/* (lambda_min, lambda_max) of the symmetric a (m x m) by cyclic Jacobi rotations on b = V^T a V,
 * V (m x m, orthogonal) the previous call's eigenvectors, updated in place (the next call's warm
 * start); b and av (m x m each): scratch */
static void eig_extremes_core(const double *a, double *v, double *b, double *av, Py_ssize_t m,
                              double *lo_out, double *hi_out)
{
    for (Py_ssize_t k = 0; k < m; k++)          /* b = V^T (a V) */
        for (Py_ssize_t c = 0; c < m; c++) {
            double t = 0.0;
            for (Py_ssize_t l = 0; l < m; l++)
                t += a[k * m + l] * v[l * m + c];
            av[k * m + c] = t;
        }
    for (Py_ssize_t r = 0; r < m; r++)
        for (Py_ssize_t c = 0; c < m; c++) {
            double s = 0.0;
            for (Py_ssize_t k = 0; k < m; k++)
                s += v[k * m + r] * av[k * m + c];
            b[r * m + c] = s;
        }
    for (int sweep = 0; sweep < JACOBI_MAX_SWEEPS; sweep++) {
        double off = 0.0, tot = 0.0;
        for (Py_ssize_t r = 0; r < m; r++)
            for (Py_ssize_t c = 0; c < m; c++) {
                double x = b[r * m + c] * b[r * m + c];
                tot += x;
                if (r != c)
                    off += x;
            }
        if (off <= JACOBI_TOL * JACOBI_TOL * tot || tot == 0.0)
            break;
        for (Py_ssize_t p = 0; p < m - 1; p++)
            for (Py_ssize_t q = p + 1; q < m; q++) {
                double bpq = b[p * m + q];
                if (bpq == 0.0)
                    continue;
                double theta = (b[q * m + q] - b[p * m + p]) / (2.0 * bpq);
                double t = 1.0 / (fabs(theta) + sqrt(theta * theta + 1.0));
                if (theta < 0.0)
                    t = -t;
                double c = 1.0 / sqrt(t * t + 1.0);
                double s = t * c;
                for (Py_ssize_t k = 0; k < m; k++) {   /* b R, then R^T (b R), then V R */
                    double x = b[k * m + p], y = b[k * m + q];
                    b[k * m + p] = c * x - s * y;
                    b[k * m + q] = s * x + c * y;
                }
                for (Py_ssize_t k = 0; k < m; k++) {
                    double x = b[p * m + k], y = b[q * m + k];
                    b[p * m + k] = c * x - s * y;
                    b[q * m + k] = s * x + c * y;
                }
                for (Py_ssize_t k = 0; k < m; k++) {
                    double x = v[k * m + p], y = v[k * m + q];
                    v[k * m + p] = c * x - s * y;
                    v[k * m + q] = s * x + c * y;
                }
            }
    }
    double lo = b[0], hi = b[0];
    for (Py_ssize_t r = 1; r < m; r++) {
        lo = pmin(lo, b[r * m + r]);
        hi = pmax(hi, b[r * m + r]);
    }
    *lo_out = lo;
    *hi_out = hi;
}

/* det of the square jac (m x m) by Gaussian elimination with partial pivoting; a: m x m scratch */
static double det_core(const double *jac, double *a, Py_ssize_t m)
{
    memcpy(a, jac, sizeof(double) * m * m);
    double det = 1.0;
    for (Py_ssize_t c = 0; c < m; c++) {
        Py_ssize_t p = c;
        for (Py_ssize_t r = c + 1; r < m; r++)
            if (fabs(a[r * m + c]) > fabs(a[p * m + c]))
                p = r;
        if (a[p * m + c] == 0.0)
            return 0.0;
        if (p != c) {
            for (Py_ssize_t k = 0; k < m; k++) {
                double t = a[c * m + k];
                a[c * m + k] = a[p * m + k];
                a[p * m + k] = t;
            }
            det = -det;
        }
        det *= a[c * m + c];
        for (Py_ssize_t r = c + 1; r < m; r++) {
            double f = a[r * m + c] / a[c * m + c];
            for (Py_ssize_t k = c; k < m; k++)
                a[r * m + k] -= f * a[c * m + k];
        }
    }
    return det;
}

/* the full diagnostics of one cycle: out = (||H||_2 (eq 10), det J or NaN, lambda_max(K), q/k or inf
 * (eqs 20, 30)), the formulas of the numpy controller's full diagnostics. vs (3 m m): the warm-start
 * eigenvectors, updated; work (3 m m), h1 (m n), scratch (2 m m): scratch. */
static void diagnose_core(const double *jac, const double *g_hat, const double *j_hat, const double *k_i,
                          const double *kp, const double *z, const double *xd_dot, double alpha, double gamma,
                          double *vs, double *work, double *h1, double *scratch, Py_ssize_t m, Py_ssize_t n,
                          double *out)
{
    double *h = work, *a = work + m * m, *b = work + 2 * m * m, *av = scratch, *dets = scratch + m * m;
    double *v0 = vs, *v1 = vs + m * m, *v2 = vs + 2 * m * m;
    double lo, hi;
    for (Py_ssize_t r = 0; r < m; r++)
        for (Py_ssize_t c = 0; c < m; c++) {
            double s = 0.0;
            for (Py_ssize_t j = 0; j < n; j++)
                s += jac[r * n + j] * g_hat[j * m + c];
            h[r * m + c] = (r == c ? 1.0 : 0.0) - s;
        }
    gram_core(h, 1, m, m, m, a);                       /* a = H^T H */
    eig_extremes_core(a, v0, b, av, m, &lo, &hi);
    double eta = sqrt(pmax(0.0, hi));
    for (Py_ssize_t r = 0; r < m; r++)                 /* H1 = (J - J-hat) + H J-hat */
        for (Py_ssize_t j = 0; j < n; j++) {
            double x = jac[r * n + j] - j_hat[r * n + j];
            for (Py_ssize_t k = 0; k < m; k++)
                x += h[r * m + k] * j_hat[k * n + j];
            h1[r * n + j] = x;
        }
    gram_core(h1, n, 1, m, n, a);                      /* a = H1 H1^T */
    eig_extremes_core(a, v1, b, av, m, &lo, &hi);
    double h1n = sqrt(pmax(0.0, hi));
    for (Py_ssize_t r = 0; r < m; r++)
        for (Py_ssize_t c = 0; c < m; c++)
            a[r * m + c] = kp[r * m + c] + k_i[r * m + c];   /* K = K_P + K_I (eq 12) */
    double k2;
    eig_extremes_core(a, v2, b, av, m, &lo, &k2);
    /* lambda_min(K_P + (1 - 1/alpha) K_I) = lo - v^T K_I v / alpha to first order in 1/alpha (v the
     * eigenvector of lo: a column of v2); the second-order term is below 1e-18 lo here */
    Py_ssize_t jmin = 0;
    for (Py_ssize_t r = 1; r < m; r++)
        if (b[r * m + r] < b[jmin * m + jmin])
            jmin = r;
    double vkv = 0.0;
    for (Py_ssize_t r = 0; r < m; r++)
        for (Py_ssize_t c = 0; c < m; c++)
            vkv += v2[r * m + jmin] * k_i[r * m + c] * v2[c * m + jmin];
    double k1 = lo - vkv / alpha;
    double det = m == n ? det_core(jac, dets, m) : NAN;
    double kk = k1 - k2 * eta;                         /* eq 20 */
    double nd = 0.0, nz = 0.0;
    for (Py_ssize_t r = 0; r < m; r++)
        nd += xd_dot[r] * xd_dot[r];
    for (Py_ssize_t j = 0; j < n; j++)
        nz += z[j] * z[j];
    double q = eta * sqrt(nd) + gamma * h1n * sqrt(nz);
    out[0] = eta;
    out[1] = det;
    out[2] = k2;
    out[3] = kk > 0 ? q / kk : INFINITY;
}

/* ------------------------------------------------------------------ arguments */

#define MAX_BUFS 48

typedef struct {
    const char *fn;          /* the function's name, for the messages */
    Py_buffer b[MAX_BUFS];
    int nb;
} args_t;

static void release_all(args_t *as)
{
    for (int i = 0; i < as->nb; i++)
        PyBuffer_Release(&as->b[i]);
    as->nb = 0;
}

static int is_float64(const Py_buffer *v)
{
    const char *f = v->format ? v->format : "B";
    if (*f == '@' || *f == '=' || *f == '<')
        f++;
    return v->itemsize == 8 && f[0] == 'd' && f[1] == '\0';
}

static int is_int64(const Py_buffer *v)
{
    const char *f = v->format ? v->format : "B";
    if (*f == '@' || *f == '=' || *f == '<')
        f++;
    return v->itemsize == 8 && (f[0] == 'l' || f[0] == 'q') && f[1] == '\0';
}

static void shape_text(char *out, size_t size, int ndim, const Py_ssize_t *shape)
{
    size_t used = (size_t)snprintf(out, size, "(");
    for (int i = 0; i < ndim && used < size; i++)
        used += (size_t)snprintf(out + used, size - used, i ? ", %zd" : "%zd", shape[i]);
    if (used < size)
        snprintf(out + used, size - used, ndim == 1 ? ",)" : ")");
}

/* The buffer of argument ``name``: C-contiguous, float64 (int64 when ``integer``), writable when
 * asked, ``ndim`` dimensions; each of d0..d2 that is >= 0 must match. NULL with ValueError set. */
static Py_buffer *arg_array(args_t *as, PyObject *o, const char *name, int integer, int writable, int ndim,
                            Py_ssize_t d0, Py_ssize_t d1, Py_ssize_t d2)
{
    const char *kind = integer ? "int64" : "float64";
    if (as->nb >= MAX_BUFS) {
        PyErr_Format(PyExc_ValueError, "%s: too many array arguments", as->fn);
        return NULL;
    }
    Py_buffer *v = &as->b[as->nb];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, v, flags) != 0) {
        PyErr_Clear();
        const char *why = "";          /* what the object's buffer lacks, when it has one */
        if (PyObject_GetBuffer(o, v, PyBUF_FULL_RO) == 0) {
            why = !PyBuffer_IsContiguous(v, 'C') ? " (this one is not C-contiguous)"
                  : writable && v->readonly ? " (this one is read-only)" : "";
            PyBuffer_Release(v);
        } else {
            PyErr_Clear();
        }
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must be a C-contiguous%s %s array, got %.80s%s",
                     as->fn, name, writable ? " writable" : "", kind, Py_TYPE(o)->tp_name, why);
        return NULL;
    }
    as->nb++;
    if (integer ? !is_int64(v) : !is_float64(v)) {
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must be %s, got items of format '%s' (%zd bytes)",
                     as->fn, name, kind, v->format ? v->format : "B", v->itemsize);
        return NULL;
    }
    Py_ssize_t want[3] = {d0, d1, d2};
    int ok = v->ndim == ndim;
    for (int i = 0; ok && i < ndim; i++)
        ok = want[i] < 0 || v->shape[i] == want[i];
    if (!ok) {
        char got[96], exp[96];
        Py_ssize_t shown[3];
        for (int i = 0; i < 3; i++)
            shown[i] = want[i];
        shape_text(got, sizeof got, v->ndim, v->shape);
        shape_text(exp, sizeof exp, ndim, shown);
        for (char *p = exp; *p; p++)   /* -1: any length */
            if (p[0] == '-' && p[1] == '1') { p[0] = '*'; memmove(p + 1, p + 2, strlen(p + 2) + 1); }
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must have shape %s, got %s", as->fn, name, exp, got);
        return NULL;
    }
    return v;
}

/* joints shape_step takes (a stack buffer) */
#define MAX_SHAPE_JOINTS 64

static inline Py_ssize_t dim(const Py_buffer *v, int i) { return v->shape[i]; }

static int arg_double(args_t *as, PyObject *o, const char *name, double *out)
{
    double v = PyFloat_AsDouble(o);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must be a number, got %.80s", as->fn, name,
                     Py_TYPE(o)->tp_name);
        return -1;
    }
    *out = v;
    return 0;
}

static int arg_int(args_t *as, PyObject *o, const char *name, Py_ssize_t *out)
{
    Py_ssize_t v = PyFloat_Check(o) ? -1 : PyNumber_AsSsize_t(o, PyExc_OverflowError);
    if (PyFloat_Check(o) || (v == -1 && PyErr_Occurred())) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must be an integer, got %.80s", as->fn, name,
                     Py_TYPE(o)->tp_name);
        return -1;
    }
    *out = v;
    return 0;
}

static int arg_bool(args_t *as, PyObject *o, const char *name, int *out)
{
    int v = PyObject_IsTrue(o);
    if (v < 0) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "%s: argument '%s' must be a truth value", as->fn, name);
        return -1;
    }
    *out = v;
    return 0;
}

static int check_nargs(args_t *as, Py_ssize_t nargs, Py_ssize_t want)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd positional arguments, got %zd", as->fn, want, nargs);
        return -1;
    }
    return 0;
}

/* The posture stack's arguments, in the kernels' order from ``a`` to ``end_frame`` (``with_mode``:
 * tmode between tjoint and end_frame), checked against m rows and n joints: every task's rows lie
 * in 0..m-1, its frame in 0..nf, its joint in 0..n-1; nf <= n (a frame per joint), end_frame <= nf. */
static int arg_chain(args_t *as, PyObject *const *args, int with_mode, Py_ssize_t m, Py_ssize_t n, chain_t *c)
{
    Py_buffer *v;
    if (arg_int(as, args[5], "nf", &c->nf) < 0)
        return -1;
    if (c->nf < 0 || c->nf > n) {
        PyErr_Format(PyExc_ValueError, "%s: argument 'nf' must be in 0..%zd (the joints), got %zd", as->fn, n, c->nf);
        return -1;
    }
    Py_ssize_t nf = c->nf;
    const char *names[5] = {"a", "ca", "sa", "d", "off"};
    const double **dst[5] = {&c->a, &c->ca, &c->sa, &c->d, &c->off};
    for (int i = 0; i < 5; i++) {
        if (!(v = arg_array(as, args[i], names[i], 0, 0, 1, nf, -1, -1)))
            return -1;
        *dst[i] = v->buf;
    }
    if (!(v = arg_array(as, args[6], "Rs", 0, 1, 3, nf + 1, 3, 3)))
        return -1;
    c->Rs = v->buf;
    if (!(v = arg_array(as, args[7], "os_", 0, 1, 2, nf + 1, 3, -1)))
        return -1;
    c->os = v->buf;
    if (!(v = arg_array(as, args[8], "ttype", 1, 0, 1, -1, -1, -1)))
        return -1;
    c->ttype = v->buf;
    Py_ssize_t k = c->k = dim(v, 0);
    if (!(v = arg_array(as, args[9], "tframe", 1, 0, 1, k, -1, -1)))
        return -1;
    c->tframe = v->buf;
    if (!(v = arg_array(as, args[10], "toff", 0, 0, 2, k, 3, -1)))
        return -1;
    c->toff = v->buf;
    if (!(v = arg_array(as, args[11], "trow", 1, 0, 1, k, -1, -1)))
        return -1;
    c->trow = v->buf;
    if (!(v = arg_array(as, args[12], "tjoint", 1, 0, 1, k, -1, -1)))
        return -1;
    c->tjoint = v->buf;
    int e = 13;
    c->tmode = NULL;
    if (with_mode) {
        if (!(v = arg_array(as, args[13], "tmode", 1, 0, 1, k, -1, -1)))
            return -1;
        c->tmode = v->buf;
        e = 14;
    }
    if (arg_int(as, args[e], "end_frame", &c->end_frame) < 0)
        return -1;
    if (c->end_frame < 0 || c->end_frame > nf) {
        PyErr_Format(PyExc_ValueError, "%s: argument 'end_frame' must be in 0..%zd (nf), got %zd", as->fn, nf,
                     c->end_frame);
        return -1;
    }
    for (Py_ssize_t t = 0; t < k; t++) {
        int64_t kind = c->ttype[t], r = c->trow[t];
        int64_t rows = kind == TASK_POSITION || kind == TASK_ORIENTATION ? 3 : 1;
        if (kind < TASK_POSITION || kind > TASK_JOINT) {
            PyErr_Format(PyExc_ValueError, "%s: task %zd: unknown kind %lld in 'ttype'", as->fn, t, (long long)kind);
            return -1;
        }
        if (r < 0 || r + rows > m) {
            PyErr_Format(PyExc_ValueError, "%s: task %zd: rows %lld..%lld of 'trow' are outside the %zd posture rows",
                         as->fn, t, (long long)r, (long long)(r + rows - 1), m);
            return -1;
        }
        if ((kind == TASK_POSITION || kind == TASK_HEIGHT) && (c->tframe[t] < 0 || c->tframe[t] > nf)) {
            PyErr_Format(PyExc_ValueError, "%s: task %zd: frame %lld of 'tframe' is not in 0..%zd", as->fn, t,
                         (long long)c->tframe[t], nf);
            return -1;
        }
        if (kind == TASK_JOINT && (c->tjoint[t] < 0 || c->tjoint[t] >= n)) {
            PyErr_Format(PyExc_ValueError, "%s: task %zd: joint %lld of 'tjoint' is not in 0..%zd", as->fn, t,
                         (long long)c->tjoint[t], n - 1);
            return -1;
        }
    }
    c->m = m;
    c->n = n;
    return 0;
}

/* ------------------------------------------------------------------ the functions */

#define ARR(var, idx, name, integer, writable, ndim, d0, d1, d2)                              \
    do {                                                                                     \
        Py_buffer *v_ = arg_array(&as, args[idx], name, integer, writable, ndim, d0, d1, d2); \
        if (!v_)                                                                             \
            goto fail;                                                                       \
        var = v_->buf;                                                                       \
    } while (0)

PyDoc_STRVAR(cycle_doc,
"cycle(q_x, theta, xd, xd_dot, first, baseline, baseline_k, a, ca, sa, d, off, nf, Rs, os_, ttype,\n"
"      tframe, toff, trow, tjoint, end_frame, k_i, kp, e_prev, c1, c2, g, j_hat, ctype, cvec1, cvec2,\n"
"      gamma_eff, omega_prev, dt, x, e, k, z, omega, theta_next) -> float\n\n"
"One controller cycle into the preallocated outputs x, e, k, z, omega, theta_next; returns ||K||_F.\n\n"
"X = f(q_x) of the posture stack, E = X_d - X; K_I,i = c1 K_I,i-1 + c2 (E_i E_i^T + E_i-1 E_i-1^T)\n"
"(eq 32, in place in k_i unless ``first``), K = K_P + K_I (eq 12; baseline_k I when ``baseline``);\n"
"Z the criterion's gradient at theta (ctype: none, joint limits with centre cvec1 and span cvec2,\n"
"minimal motion towards cvec1); Omega = G-hat (dX_d + K E) + gamma_eff (I - G-hat J-hat) Z (eqs 34,\n"
"39); Theta_i+1 = Theta_i + dt/2 (Omega_i + Omega_i-1) (eq 33). SI units: m, rad, s.");

static PyObject *py_cycle(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "cycle"};
    chain_t c;
    cycle_t a;
    Py_buffer *v;
    if (check_nargs(&as, nargs, 40) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[1], "theta", 0, 0, 1, -1, -1, -1)))
        goto fail;
    a.theta = v->buf;
    Py_ssize_t n = dim(v, 0);
    if (!(v = arg_array(&as, args[34], "x", 0, 1, 1, -1, -1, -1)))
        goto fail;
    a.x = v->buf;
    Py_ssize_t m = dim(v, 0);
    ARR(a.q_x, 0, "q_x", 0, 0, 1, n, -1, -1);
    ARR(a.xd, 2, "xd", 0, 0, 1, m, -1, -1);
    ARR(a.xd_dot, 3, "xd_dot", 0, 0, 1, m, -1, -1);
    if (arg_bool(&as, args[4], "first", &a.first) < 0 || arg_bool(&as, args[5], "baseline", &a.baseline) < 0
        || arg_double(&as, args[6], "baseline_k", &a.baseline_k) < 0)
        goto fail;
    if (arg_chain(&as, args + 7, 0, m, n, &c) < 0)
        goto fail;
    ARR(a.k_i, 21, "k_i", 0, 1, 2, m, m, -1);
    ARR(a.kp, 22, "kp", 0, 0, 2, m, m, -1);
    ARR(a.e_prev, 23, "e_prev", 0, 0, 1, m, -1, -1);
    if (arg_double(&as, args[24], "c1", &a.c1) < 0 || arg_double(&as, args[25], "c2", &a.c2) < 0)
        goto fail;
    ARR(a.g, 26, "g", 0, 0, 2, n, m, -1);
    ARR(a.j_hat, 27, "j_hat", 0, 0, 2, m, n, -1);
    Py_ssize_t ctype;
    if (arg_int(&as, args[28], "ctype", &ctype) < 0)
        goto fail;
    a.ctype = ctype;
    ARR(a.cvec1, 29, "cvec1", 0, 0, 1, n, -1, -1);
    ARR(a.cvec2, 30, "cvec2", 0, 0, 1, n, -1, -1);
    if (arg_double(&as, args[31], "gamma_eff", &a.gamma_eff) < 0)
        goto fail;
    ARR(a.omega_prev, 32, "omega_prev", 0, 0, 1, n, -1, -1);
    if (arg_double(&as, args[33], "dt", &a.dt) < 0)
        goto fail;
    ARR(a.e, 35, "e", 0, 1, 1, m, -1, -1);
    ARR(a.k, 36, "k", 0, 1, 2, m, m, -1);
    ARR(a.z, 37, "z", 0, 1, 1, n, -1, -1);
    ARR(a.omega, 38, "omega", 0, 1, 1, n, -1, -1);
    ARR(a.theta_next, 39, "theta_next", 0, 1, 1, n, -1, -1);
    double kf = cycle_core(&c, &a);
    release_all(&as);
    return PyFloat_FromDouble(kf);
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(jacobian_doc,
"jacobian(q, a, ca, sa, d, off, nf, Rs, os_, ttype, tframe, toff, trow, tjoint, tmode, end_frame, jac)\n\n"
"J = dX/dq (eq 5) of the posture stack at q (rad) into jac (m x n): a_j x (p - o_j) for points,\n"
"L(phi) J_w (tmode 0, exact) or the joint axes (tmode 1, geometric) for the orientation, unit rows\n"
"for joints.");

static PyObject *py_jacobian(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "jacobian"};
    chain_t c;
    Py_buffer *v;
    const double *q;
    if (check_nargs(&as, nargs, 17) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[16], "jac", 0, 1, 2, -1, -1, -1)))
        goto fail;
    double *jac = v->buf;
    Py_ssize_t m = dim(v, 0), n = dim(v, 1);
    ARR(q, 0, "q", 0, 0, 1, n, -1, -1);
    if (arg_chain(&as, args + 1, 1, m, n, &c) < 0)
        goto fail;
    jacobian_core(q, &c, jac);
    release_all(&as);
    Py_RETURN_NONE;
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(gram_doc, "gram(a, out)\n\nout = a a^T (a: m x k, out: m x m).");

static PyObject *py_gram(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "gram"};
    Py_buffer *v;
    double *out;
    if (check_nargs(&as, nargs, 2) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "a", 0, 0, 2, -1, -1, -1)))
        goto fail;
    const double *a = v->buf;
    Py_ssize_t m = dim(v, 0), k = dim(v, 1);
    ARR(out, 1, "out", 0, 1, 2, m, m, -1);
    gram_core(a, k, 1, m, k, out);
    release_all(&as);
    Py_RETURN_NONE;
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(update_doc,
"update(q, a, ca, sa, d, off, nf, Rs, os_, ttype, tframe, toff, trow, tjoint, tmode, end_frame,\n"
"       damping, beta0, w0, jac, g) -> (w, beta, ok)\n\n"
"The pseudoinverse update (eqs 37, 38) at joints q (rad) into jac (m x n) and g (n x m).\n\n"
"damping: UPDATE_MANIPULABILITY (beta of eq 38 from w = sqrt(det J J^T)), UPDATE_NONE (beta = 0,\n"
"eq 35) or UPDATE_JACOBIAN_ONLY (J only; the caller inverts). ok is False when J J^T + beta I is\n"
"not positive definite (g is then not written).");

static PyObject *py_update(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "update"};
    chain_t c;
    Py_buffer *v;
    const double *q;
    double *g, beta0, w0, w, beta;
    Py_ssize_t damping;
    if (check_nargs(&as, nargs, 21) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[19], "jac", 0, 1, 2, -1, -1, -1)))
        goto fail;
    double *jac = v->buf;
    Py_ssize_t m = dim(v, 0), n = dim(v, 1);
    ARR(q, 0, "q", 0, 0, 1, n, -1, -1);
    if (arg_chain(&as, args + 1, 1, m, n, &c) < 0)
        goto fail;
    if (arg_int(&as, args[16], "damping", &damping) < 0 || arg_double(&as, args[17], "beta0", &beta0) < 0
        || arg_double(&as, args[18], "w0", &w0) < 0)
        goto fail;
    ARR(g, 20, "g", 0, 1, 2, n, m, -1);
    double *scratch = PyMem_Malloc(sizeof(double) * (3 * m * m + m * n + 1));
    if (!scratch) {
        PyErr_NoMemory();
        goto fail;
    }
    int ok = update_core(q, &c, damping, beta0, w0, jac, g, scratch, &w, &beta);
    PyMem_Free(scratch);
    release_all(&as);
    return Py_BuildValue("(ddO)", w, beta, ok ? Py_True : Py_False);
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(observe_doc,
"observe(x, x_prev, q, q_prev, j_hat, inv_scale) -> float\n\n"
"The event trigger's estimate of one cycle: max_k |(x - x_prev)_k - (J-hat (q - q_prev))_k| *\n"
"inv_scale_k (in thresholds), then x_prev, q_prev <- x, q (rakcd.core.controller.trigger.observe).");

static PyObject *py_observe(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "observe"};
    Py_buffer *v;
    const double *x, *q, *inv_scale;
    double *x_prev, *q_prev;
    if (check_nargs(&as, nargs, 6) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[4], "j_hat", 0, 0, 2, -1, -1, -1)))
        goto fail;
    const double *j_hat = v->buf;
    Py_ssize_t m = dim(v, 0), n = dim(v, 1);
    ARR(x, 0, "x", 0, 0, 1, m, -1, -1);
    ARR(x_prev, 1, "x_prev", 0, 1, 1, m, -1, -1);
    ARR(q, 2, "q", 0, 0, 1, n, -1, -1);
    ARR(q_prev, 3, "q_prev", 0, 1, 1, n, -1, -1);
    ARR(inv_scale, 5, "inv_scale", 0, 0, 1, m, -1, -1);
    double worst = observe_core(x, x_prev, q, q_prev, j_hat, inv_scale, m, n);
    release_all(&as);
    return PyFloat_FromDouble(worst);
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(eig_doc,
"eig_extremes_sym(a, v, b) -> (lambda_min, lambda_max)\n\n"
"The extreme eigenvalues of the symmetric a (m x m) by cyclic Jacobi rotations on b = V^T a V, V the\n"
"previous call's eigenvectors (orthogonal, updated in place: the next call's warm start; b: scratch).");

static PyObject *py_eig_extremes_sym(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "eig_extremes_sym"};
    Py_buffer *v;
    double *vv, *b, lo, hi;
    if (check_nargs(&as, nargs, 3) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "a", 0, 0, 2, -1, -1, -1)))
        goto fail;
    const double *a = v->buf;
    Py_ssize_t m = dim(v, 0);
    if (dim(v, 1) != m || m < 1) {
        PyErr_Format(PyExc_ValueError, "eig_extremes_sym: argument 'a' must be square and not empty");
        goto fail;
    }
    ARR(vv, 1, "v", 0, 1, 2, m, m, -1);
    ARR(b, 2, "b", 0, 1, 2, m, m, -1);
    double *av = PyMem_Malloc(sizeof(double) * m * m);
    if (!av) {
        PyErr_NoMemory();
        goto fail;
    }
    eig_extremes_core(a, vv, b, av, m, &lo, &hi);
    PyMem_Free(av);
    release_all(&as);
    return Py_BuildValue("(dd)", lo, hi);
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(det_doc, "det_small(jac) -> float\n\ndet of a square matrix by Gaussian elimination with partial pivoting.");

static PyObject *py_det_small(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "det_small"};
    Py_buffer *v;
    if (check_nargs(&as, nargs, 1) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "jac", 0, 0, 2, -1, -1, -1)))
        goto fail;
    Py_ssize_t m = dim(v, 0);
    if (dim(v, 1) != m) {
        PyErr_Format(PyExc_ValueError, "det_small: argument 'jac' must be square, got (%zd, %zd)", m, dim(v, 1));
        goto fail;
    }
    double *a = PyMem_Malloc(sizeof(double) * (m * m + 1));
    if (!a) {
        PyErr_NoMemory();
        goto fail;
    }
    double det = det_core(v->buf, a, m);
    PyMem_Free(a);
    release_all(&as);
    return PyFloat_FromDouble(det);
fail:
    release_all(&as);
    return NULL;
}

PyDoc_STRVAR(diagnose_doc,
"diagnose_cycle(jac, g_hat, j_hat, k_i, kp, z, xd_dot, alpha, gamma, vs, work, h1)\n"
"    -> (||H||_2, det J or NaN, lambda_max(K), q/k or inf)\n\n"
"The full diagnostics of one cycle: H = I - J G-hat (eq 10), K = K_P + K_I (eq 12), the bound\n"
"q/k of eqs 20, 30. vs (3, m, m): the warm-start eigenvectors (identity at first), updated;\n"
"work (3, m, m) and h1 (m, n): scratch.");

static PyObject *py_diagnose_cycle(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "diagnose_cycle"};
    Py_buffer *v;
    const double *g_hat, *j_hat, *k_i, *kp, *z, *xd_dot;
    double *vs, *work, *h1, alpha, gamma, out[4];
    if (check_nargs(&as, nargs, 12) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "jac", 0, 0, 2, -1, -1, -1)))
        goto fail;
    const double *jac = v->buf;
    Py_ssize_t m = dim(v, 0), n = dim(v, 1);
    if (m < 1) {
        PyErr_Format(PyExc_ValueError, "diagnose_cycle: argument 'jac' has no rows");
        goto fail;
    }
    ARR(g_hat, 1, "g_hat", 0, 0, 2, n, m, -1);
    ARR(j_hat, 2, "j_hat", 0, 0, 2, m, n, -1);
    ARR(k_i, 3, "k_i", 0, 0, 2, m, m, -1);
    ARR(kp, 4, "kp", 0, 0, 2, m, m, -1);
    ARR(z, 5, "z", 0, 0, 1, n, -1, -1);
    ARR(xd_dot, 6, "xd_dot", 0, 0, 1, m, -1, -1);
    if (arg_double(&as, args[7], "alpha", &alpha) < 0 || arg_double(&as, args[8], "gamma", &gamma) < 0)
        goto fail;
    ARR(vs, 9, "vs", 0, 1, 3, 3, m, m);
    ARR(work, 10, "work", 0, 1, 3, 3, m, m);
    ARR(h1, 11, "h1", 0, 1, 2, m, n, -1);
    double *scratch = PyMem_Malloc(sizeof(double) * 2 * m * m);
    if (!scratch) {
        PyErr_NoMemory();
        goto fail;
    }
    diagnose_core(jac, g_hat, j_hat, k_i, kp, z, xd_dot, alpha, gamma, vs, work, h1, scratch, m, n, out);
    PyMem_Free(scratch);
    release_all(&as);
    return Py_BuildValue("(dddd)", out[0], out[1], out[2], out[3]);
fail:
    release_all(&as);
    return NULL;
}

/* ------------------------------------------------------------------ the whole run */

typedef struct {
    const double *theta0, *xd, *xdd;
    Py_ssize_t steps, nu;
    int delay;
    int64_t damping;
    double beta0, w0;
    const double *kp, *k0;
    double c1, c2;
    int64_t ctype;
    const double *cvec1, *cvec2;
    double gamma, dt, alpha;
    int baseline;
    double baseline_k;
    const double *accel_bound, *q_lo, *q_hi, *brake;
    double *q_out, *x_out, *e_out, *diag_out, *wb_out;
} run_t;

/* a whole run of the periodic schedule; returns the status, sets *done and *updates; -1: no memory */
static int run_periodic_core(chain_t *c, const run_t *p, Py_ssize_t *done, Py_ssize_t *updates_out)
{
    Py_ssize_t m = c->m, n = c->n, steps = p->steps;
    size_t need = (size_t)(6 * n + 4 * m + 2 * m * m + 6 * n * m + m * n + 3 * m * m + 3 * m * m + m * n
                           + 3 * m * m + m * n + 2 * m * m + 1);
    double *mem = PyMem_Malloc(sizeof(double) * need);
    if (!mem)
        return -1;
    double *at = mem;
#define TAKE(len) (at += (len), at - (len))
    double *theta = TAKE(n), *theta_next = TAKE(n), *theta_prev = TAKE(n);
    double *omega = TAKE(n), *omega_prev = TAKE(n), *z = TAKE(n);
    double *e = TAKE(m), *e_prev = TAKE(m), *x = TAKE(m), *wb_unused = TAKE(m);
    double *k_i = TAKE(m * m), *k = TAKE(m * m);
    double *g_hat = TAKE(n * m), *j_hat = TAKE(m * n), *g_new = TAKE(n * m), *j_new = TAKE(m * n);
    double *g_pend = TAKE(n * m), *j_pend = TAKE(m * n);
    double *jac = TAKE(m * n);
    double *vs = TAKE(3 * m * m), *work = TAKE(3 * m * m), *h1 = TAKE(m * n);
    double *upd_scratch = TAKE(3 * m * m + m * n), *diag_scratch = TAKE(2 * m * m);
#undef TAKE
    (void)wb_unused;
    memcpy(theta, p->theta0, sizeof(double) * n);
    memcpy(theta_prev, p->theta0, sizeof(double) * n);
    memset(omega_prev, 0, sizeof(double) * n);
    memset(e_prev, 0, sizeof(double) * m);
    memcpy(k_i, p->k0, sizeof(double) * m * m);
    memset(g_hat, 0, sizeof(double) * n * m);
    memset(j_hat, 0, sizeof(double) * m * n);
    memset(g_pend, 0, sizeof(double) * n * m);
    memset(j_pend, 0, sizeof(double) * m * n);
    memset(vs, 0, sizeof(double) * 3 * m * m);
    for (Py_ssize_t r = 0; r < m; r++)
        vs[r * m + r] = vs[m * m + r * m + r] = vs[2 * m * m + r * m + r] = 1.0;
    for (Py_ssize_t j = 0; j < n; j++)
        p->q_out[j] = p->theta0[j];
    Py_ssize_t updates = 0;
    double w = 0.0, beta = 0.0;
    int limited = 0;                       /* the last set-point was limited: K_I held */
    int status = 0;
    Py_ssize_t i;
    cycle_t a = {.theta = theta, .q_x = theta, .baseline = p->baseline, .baseline_k = p->baseline_k,
                 .k_i = k_i, .kp = p->kp, .e_prev = e_prev, .c1 = p->c1, .c2 = p->c2, .g = g_hat, .j_hat = j_hat,
                 .ctype = p->ctype, .cvec1 = p->cvec1, .cvec2 = p->cvec2, .gamma_eff = p->gamma,
                 .omega_prev = omega_prev, .dt = p->dt, .x = x, .e = e, .k = k, .z = z, .omega = omega,
                 .theta_next = theta_next};
    for (i = 0; i < steps; i++) {
        if (i == 0 || (p->nu > 0 && i % p->nu == 0)) {
            if (!update_core(theta, c, p->damping, p->beta0, p->w0, j_new, g_new, upd_scratch, &w, &beta)) {
                status = 2;
                break;
            }
            updates++;
            int fresh = i == 0 || !p->delay;   /* eq 39: the one computed a T_J ago */
            for (Py_ssize_t r = 0; r < m; r++)
                for (Py_ssize_t j = 0; j < n; j++) {
                    g_hat[j * m + r] = fresh ? g_new[j * m + r] : g_pend[j * m + r];
                    j_hat[r * n + j] = fresh ? j_new[r * n + j] : j_pend[r * n + j];
                    g_pend[j * m + r] = g_new[j * m + r];
                    j_pend[r * n + j] = j_new[r * n + j];
                }
        }
        jacobian_core(theta, c, jac);
        a.first = i == 0 || limited;
        a.xd = p->xd + i * m;
        a.xd_dot = p->xdd + i * m;
        cycle_core(c, &a);
        double rr = 0.0;                   /* the acceleration bound (shaping.AccelLimiter) */
        for (Py_ssize_t j = 0; j < n; j++) {
            double dd = fabs(theta_next[j] - 2.0 * theta[j] + theta_prev[j]) / p->accel_bound[j];
            if (dd > rr)
                rr = dd;
        }
        limited = rr > 1.0;
        if (limited)
            for (Py_ssize_t j = 0; j < n; j++)
                theta_next[j] -= (theta_next[j] - 2.0 * theta[j] + theta_prev[j]) * (1.0 - 1.0 / rr);
        for (Py_ssize_t j = 0; j < n; j++) {   /* the braking curve (shaping.brake_room) */
            double b = p->brake[j];
            if (!isfinite(b))
                continue;
            double v = theta_next[j] - theta[j];
            double room_up = p->q_hi[j] - theta[j];
            double room_down = theta[j] - p->q_lo[j];
            room_up = pmax(room_up, 0.0);
            room_down = pmax(room_down, 0.0);
            double up = pmin(sqrt(2.0 * b * room_up + 0.25 * b * b) - 0.5 * b, room_up);
            double down = pmin(sqrt(2.0 * b * room_down + 0.25 * b * b) - 0.5 * b, room_down);
            double vc = pmin(pmax(v, -down), up);
            if (vc != v) {
                theta_next[j] = theta[j] + vc;
                limited = 1;
            }
        }
        diagnose_core(jac, g_hat, j_hat, k_i, p->kp, z, p->xdd + i * m, p->alpha, p->gamma, vs, work, h1,
                      diag_scratch, m, n, p->diag_out + 4 * i);
        p->wb_out[2 * i] = w;
        p->wb_out[2 * i + 1] = beta;
        int finite = 1;
        for (Py_ssize_t j = 0; j < n; j++) {
            p->q_out[(i + 1) * n + j] = theta_next[j];
            finite = finite && isfinite(theta_next[j]);
        }
        for (Py_ssize_t r = 0; r < m; r++) {
            p->x_out[i * m + r] = x[r];
            p->e_out[i * m + r] = e[r];
            finite = finite && isfinite(e[r]);
        }
        if (!finite) {
            i++;
            status = 1;
            break;
        }
        for (Py_ssize_t j = 0; j < n; j++) {
            omega_prev[j] = omega[j];
            theta_prev[j] = theta[j];
            theta[j] = theta_next[j];
        }
        for (Py_ssize_t r = 0; r < m; r++)
            e_prev[r] = e[r];
    }
    PyMem_Free(mem);
    *done = i;
    *updates_out = updates;
    return status;
}

PyDoc_STRVAR(run_periodic_doc,
"run_periodic(theta0, xd, xdd, nu, delay, a, ca, sa, d, off, nf, Rs, os_, ttype, tframe, toff, trow,\n"
"             tjoint, tmode, end_frame, damping, beta0, w0, kp, k0, c1, c2, ctype, cvec1, cvec2, gamma,\n"
"             dt, alpha, baseline, baseline_k, accel_bound, q_lo, q_hi, brake, q_out, x_out, e_out,\n"
"             diag_out, wb_out) -> (cycles run, updates, status)\n\n"
"A whole run of the periodic schedule (eq 39) with X from Theta_i (the paper's scheme): update every\n"
"nu cycles (nu <= 0: only at i = 0), cycle every cycle. Records Theta_i+1 (q_out, steps + 1 rows),\n"
"X, E, and per cycle diag_out = (||H||, det J, lambda_max K, q/k) and wb_out = (w, beta) of the last\n"
"update. status 0 ran to the end, 1 stopped on a non-finite value, 2 J J^T + beta I not positive\n"
"definite at an update (the caller redoes the run on numpy, which says how). accel_bound: per joint\n"
"the largest second difference of the set-points (rad; inf: none), applied as\n"
"rakcd.core.motion.shaping.AccelLimiter does, with its braking curve toward q_lo, q_hi (brake: the\n"
"deceleration per period, inf off the curve). Runs without the GIL.");

static PyObject *py_run_periodic(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "run_periodic"};
    chain_t c;
    run_t p;
    Py_buffer *v;
    Py_ssize_t damping, ctype;
    if (check_nargs(&as, nargs, 44) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "theta0", 0, 0, 1, -1, -1, -1)))
        goto fail;
    p.theta0 = v->buf;
    Py_ssize_t n = dim(v, 0);
    if (!(v = arg_array(&as, args[1], "xd", 0, 0, 2, -1, -1, -1)))
        goto fail;
    p.xd = v->buf;
    Py_ssize_t steps = p.steps = dim(v, 0), m = dim(v, 1);
    if (m < 1 || n < 1) {
        PyErr_Format(PyExc_ValueError, "run_periodic: needs at least one posture row and one joint");
        goto fail;
    }
    ARR(p.xdd, 2, "xdd", 0, 0, 2, steps, m, -1);
    if (arg_int(&as, args[3], "nu", &p.nu) < 0 || arg_bool(&as, args[4], "delay", &p.delay) < 0)
        goto fail;
    if (arg_chain(&as, args + 5, 1, m, n, &c) < 0)
        goto fail;
    if (arg_int(&as, args[20], "damping", &damping) < 0 || arg_double(&as, args[21], "beta0", &p.beta0) < 0
        || arg_double(&as, args[22], "w0", &p.w0) < 0)
        goto fail;
    p.damping = damping;
    ARR(p.kp, 23, "kp", 0, 0, 2, m, m, -1);
    ARR(p.k0, 24, "k0", 0, 0, 2, m, m, -1);
    if (arg_double(&as, args[25], "c1", &p.c1) < 0 || arg_double(&as, args[26], "c2", &p.c2) < 0
        || arg_int(&as, args[27], "ctype", &ctype) < 0)
        goto fail;
    p.ctype = ctype;
    ARR(p.cvec1, 28, "cvec1", 0, 0, 1, n, -1, -1);
    ARR(p.cvec2, 29, "cvec2", 0, 0, 1, n, -1, -1);
    if (arg_double(&as, args[30], "gamma", &p.gamma) < 0 || arg_double(&as, args[31], "dt", &p.dt) < 0
        || arg_double(&as, args[32], "alpha", &p.alpha) < 0 || arg_bool(&as, args[33], "baseline", &p.baseline) < 0
        || arg_double(&as, args[34], "baseline_k", &p.baseline_k) < 0)
        goto fail;
    ARR(p.accel_bound, 35, "accel_bound", 0, 0, 1, n, -1, -1);
    ARR(p.q_lo, 36, "q_lo", 0, 0, 1, n, -1, -1);
    ARR(p.q_hi, 37, "q_hi", 0, 0, 1, n, -1, -1);
    ARR(p.brake, 38, "brake", 0, 0, 1, n, -1, -1);
    ARR(p.q_out, 39, "q_out", 0, 1, 2, steps + 1, n, -1);
    ARR(p.x_out, 40, "x_out", 0, 1, 2, steps, m, -1);
    ARR(p.e_out, 41, "e_out", 0, 1, 2, steps, m, -1);
    ARR(p.diag_out, 42, "diag_out", 0, 1, 2, steps, 4, -1);
    ARR(p.wb_out, 43, "wb_out", 0, 1, 2, steps, 2, -1);
    Py_ssize_t done = 0, updates = 0;
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = run_periodic_core(&c, &p, &done, &updates);
    Py_END_ALLOW_THREADS
    release_all(&as);
    if (status < 0)
        return PyErr_NoMemory();
    return Py_BuildValue("(nni)", done, updates, status);
fail:
    release_all(&as);
    return NULL;
}

/* ------------------------------------------------------------------ the module */

PyDoc_STRVAR(shape_doc,
"shape_step(q_next, q, q_prev, inv_bound, q_lo, q_hi, brake) -> (limited, ratio)\n\n"
"The acceleration bound of one set-point step, in the operations of\n"
"rakcd.core.motion.shaping.AccelLimiter.apply: d = q_next - 2 q + q_prev (the second difference),\n"
"r = max_j |d_j| inv_bound_j (0: no bound on that joint); r > 1 takes (1 - 1/r) d off q_next, so the\n"
"largest |d_j| inv_bound_j becomes 1; then the braking curve toward q_lo, q_hi: the step v of a\n"
"joint with a finite brake b (the deceleration per period) is kept within\n"
"min(sqrt(2 b room + b^2/4) - b/2, room) of the room left to each limit. q_next (n,) is changed in\n"
"place, q_prev (n,) becomes q. Returns whether the step was changed and r. rad.");

/* The acceleration bound and the braking curve of one step (the operations shape_doc names):
 * q_next changed in place, q_prev := q; returns whether the step was changed, *ratio the demand r. */
static int shape_core(Py_ssize_t n, double *qn, const double *qc, double *qp, const double *inv, const double *lo,
                      const double *hi, const double *brake, double *ratio)
{
    double d[MAX_SHAPE_JOINTS];
    double r = 0.0;
    for (Py_ssize_t j = 0; j < n; j++) {
        d[j] = qn[j] - 2.0 * qc[j] + qp[j];
        double a = fabs(d[j]) * inv[j];
        if (j == 0 || a > r)
            r = a;
    }
    int limited = r > 1.0;
    if (limited) {
        double f = 1.0 - 1.0 / r;
        for (Py_ssize_t j = 0; j < n; j++)
            qn[j] = qn[j] - d[j] * f;
    }
    for (Py_ssize_t j = 0; j < n; j++) {
        double b = brake[j];
        if (!isfinite(b))
            continue;
        double step = qn[j] - qc[j];
        double room_up = hi[j] - qc[j], room_down = qc[j] - lo[j];
        room_up = room_up < 0.0 ? 0.0 : room_up;
        room_down = room_down < 0.0 ? 0.0 : room_down;
        double up = sqrt(2.0 * b * room_up + 0.25 * b * b) - 0.5 * b;
        double down = sqrt(2.0 * b * room_down + 0.25 * b * b) - 0.5 * b;
        up = room_up < up ? room_up : up;
        down = room_down < down ? room_down : down;
        double t = -down > step ? -down : step;
        double vc = up < t ? up : t;
        if (vc != step) {
            qn[j] = qc[j] + vc;
            limited = 1;
        }
    }
    for (Py_ssize_t j = 0; j < n; j++)
        qp[j] = qc[j];
    *ratio = r;
    return limited;
}

static PyObject *py_shape_step(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "shape_step"};
    double *qn, *qc, *qp, *inv, *lo, *hi, *brake;
    Py_buffer *v;
    if (check_nargs(&as, nargs, 7) < 0)
        return NULL;
    if (!(v = arg_array(&as, args[0], "q_next", 0, 1, 1, -1, -1, -1)))
        goto fail;
    qn = v->buf;
    Py_ssize_t n = dim(v, 0);
    if (n > MAX_SHAPE_JOINTS) {
        PyErr_Format(PyExc_ValueError, "shape_step: at most %d joints, got %zd", MAX_SHAPE_JOINTS, n);
        goto fail;
    }
    ARR(qc, 1, "q", 0, 0, 1, n, -1, -1);
    ARR(qp, 2, "q_prev", 0, 1, 1, n, -1, -1);
    ARR(inv, 3, "inv_bound", 0, 0, 1, n, -1, -1);
    ARR(lo, 4, "q_lo", 0, 0, 1, n, -1, -1);
    ARR(hi, 5, "q_hi", 0, 0, 1, n, -1, -1);
    ARR(brake, 6, "brake", 0, 0, 1, n, -1, -1);
    double r;
    int limited = shape_core(n, qn, qc, qp, inv, lo, hi, brake, &r);
    release_all(&as);
    return Py_BuildValue("(Nd)", PyBool_FromLong(limited), r);
fail:
    release_all(&as);
    return NULL;
}

/* ------------------------------------------------------------------ the bound cycle */

/* A run's whole cycle, bound once to its arrays: the measured-mode deviation, the controller cycle
 * (cycle_core), the acceleration bound (shape_core) and the trapezoid's bookkeeping, in one call. The
 * arrays stay owned by the Python objects they belong to; the object holds their buffers (and so
 * keeps them alive) until it is freed. */
typedef struct {
    PyObject_HEAD
    args_t as;
    chain_t c;
    cycle_t a;
    double *theta, *theta_next, *omega, *omega_prev, *e, *e_prev, *qx, *dev, *qd;
    double dev_gain;
    int have_dev, shape;
    double *prev;
    const double *inv, *lo, *hi, *brake;
    const double *samples;                  /* (rows, 2 m): X_d then dX_d of each period, or NULL */
    Py_ssize_t sample_rows;
    double *xd, *xd_dot;
} StepperObject;

static void stepper_dealloc(StepperObject *self)
{
    release_all(&self->as);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

PyDoc_STRVAR(stepper_step_doc,
"step(q_meas, q_ref, first, gamma_eff, row) -> (k_norm, limited, ratio)\n\n"
"One cycle of the bound run on this cycle's X_d, dX_d (the bound xd, xd_dot; row >= 0: first copied\n"
"there from that row of the bound samples), X from the joints\n"
"written to qx: Theta_i (q_meas None), q_meas (q_ref None), or Theta_i + D with\n"
"D += gain (q_meas - q_ref - D) (D set to the first deviation; the runner's measured mode). Then the cycle\n"
"(``cycle``), the bound of the step Theta_i -> Theta_i+1 (``shape_step``, when bound with shape),\n"
"qd = (Theta_i+1 - Theta_i) / dt when it limited the step, else Omega_i, and Omega_i-1 := Omega_i,\n"
"E_i-1 := E_i, Theta_i := Theta_i+1. Returns ||K||_F, whether the step was limited and the demand r.");

static PyObject *stepper_step(StepperObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    args_t as = {.fn = "Stepper.step"};
    Py_ssize_t n = self->c.n, m = self->c.m;
    cycle_t *a = &self->a;
    if (check_nargs(&as, nargs, 5) < 0)
        return NULL;
    const double *qm = NULL, *qr = NULL;
    Py_ssize_t row;
    Py_buffer *v;
    if (args[0] != Py_None) {
        if (!(v = arg_array(&as, args[0], "q_meas", 0, 0, 1, n, -1, -1)))
            goto fail;
        qm = v->buf;
        if (args[1] != Py_None) {
            if (!(v = arg_array(&as, args[1], "q_ref", 0, 0, 1, n, -1, -1)))
                goto fail;
            qr = v->buf;
        }
    }
    int first;
    double gamma_eff;
    if (arg_bool(&as, args[2], "first", &first) < 0 || arg_double(&as, args[3], "gamma_eff", &gamma_eff) < 0
        || arg_int(&as, args[4], "row", &row) < 0)
        goto fail;
    if (row >= self->sample_rows) {
        PyErr_Format(PyExc_ValueError, "Stepper.step: row %zd of %zd bound samples", row, self->sample_rows);
        goto fail;
    }
    a->first = first;                         /* every argument checked: nothing changed before */
    a->gamma_eff = gamma_eff;
    if (row >= 0) {
        const double *r = self->samples + row * 2 * m;
        for (Py_ssize_t i = 0; i < m; i++) {
            self->xd[i] = r[i];
            self->xd_dot[i] = r[m + i];
        }
    }
    for (Py_ssize_t j = 0; j < n; j++) {   /* the joints X comes from, kept in qx */
        if (qm == NULL) {
            self->qx[j] = self->theta[j];
        } else if (qr == NULL) {
            self->qx[j] = qm[j];
        } else {
            double d = qm[j] - qr[j];
            self->dev[j] = self->have_dev ? self->dev[j] + self->dev_gain * (d - self->dev[j]) : d;
            self->qx[j] = self->theta[j] + self->dev[j];
        }
    }
    if (qm != NULL && qr != NULL)
        self->have_dev = 1;
    a->q_x = self->qx;
    double kf = cycle_core(&self->c, a);
    double r = 0.0;
    int limited = 0;
    if (self->shape)
        limited = shape_core(n, self->theta_next, self->theta, self->prev, self->inv, self->lo, self->hi,
                             self->brake, &r);
    for (Py_ssize_t j = 0; j < n; j++) {
        self->qd[j] = limited ? (self->theta_next[j] - self->theta[j]) / a->dt : self->omega[j];
        self->omega_prev[j] = self->omega[j];
        self->theta[j] = self->theta_next[j];
    }
    for (Py_ssize_t r_ = 0; r_ < m; r_++)
        self->e_prev[r_] = self->e[r_];
    release_all(&as);
    return Py_BuildValue("(dNd)", kf, PyBool_FromLong(limited), r);
fail:
    release_all(&as);
    return NULL;
}

static PyMethodDef stepper_methods[] = {
    {"step", (PyCFunction)(void (*)(void))stepper_step, METH_FASTCALL, stepper_step_doc},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepperType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "rakcd.compiled._kernels.Stepper",
    .tp_basicsize = sizeof(StepperObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "A run's cycle bound to its arrays (made by ``stepper``).",
    .tp_dealloc = (destructor)stepper_dealloc,
    .tp_methods = stepper_methods,
};

PyDoc_STRVAR(stepper_doc,
"stepper(a, ca, sa, d, off, nf, Rs, os_, ttype, tframe, toff, trow, tjoint, end_frame, baseline,\n"
"        baseline_k, k_i, kp, c1, c2, g, j_hat, ctype, cvec1, cvec2, dt, theta, theta_next, omega,\n"
"        omega_prev, e, e_prev, x, k, z, xd, xd_dot, qx, dev, dev_gain, qd, shape, q_prev, inv_bound,\n"
"        q_lo, q_hi, brake, samples) -> Stepper\n\n"
"Bind one run's cycle to its arrays (``cycle``'s, the runner's X_d, dX_d, measured-mode joints\n"
"qx, deviation dev (its first value taken as it is: the first step with q_ref starts the filter) with\n"
"its filter gain, joint rates qd, and ``shape_step``'s when ``shape``): the\n"
"samples (rows, 2 m): the rows ``step(..., row)`` copies X_d, dX_d from (0 rows: none). The\n"
"arrays are read and written in place by every Stepper.step, so none of them may be replaced\n"
"while it lives. Theta_i+1 goes to theta_next, then to theta; SI units.");

static PyObject *py_stepper(PyObject *self_, PyObject *const *args, Py_ssize_t nargs)
{
    StepperObject *s = PyObject_New(StepperObject, &StepperType);
    if (!s)
        return NULL;
    s->as = (args_t){.fn = "stepper"};
    args_t *as = &s->as;
    cycle_t *a = &s->a;
    Py_buffer *v;
    if (check_nargs(as, nargs, 48) < 0)
        goto fail;
    if (!(v = arg_array(as, args[26], "theta", 0, 1, 1, -1, -1, -1)))
        goto fail;
    s->theta = v->buf;
    a->theta = s->theta;
    Py_ssize_t n = dim(v, 0);
    if (n > MAX_SHAPE_JOINTS) {
        PyErr_Format(PyExc_ValueError, "stepper: at most %d joints, got %zd", MAX_SHAPE_JOINTS, n);
        goto fail;
    }
    if (!(v = arg_array(as, args[32], "x", 0, 1, 1, -1, -1, -1)))
        goto fail;
    a->x = v->buf;
    Py_ssize_t m = dim(v, 0);
    if (arg_chain(as, args, 0, m, n, &s->c) < 0)
        goto fail;
#define SARR(var, idx, name, writable, ndim, d0, d1)                                          \
    do {                                                                                  \
        Py_buffer *v_ = arg_array(as, args[idx], name, 0, writable, ndim, d0, d1, -1);      \
        if (!v_)                                                                          \
            goto fail;                                                                    \
        var = v_->buf;                                                                    \
    } while (0)
    if (arg_bool(as, args[14], "baseline", &a->baseline) < 0 || arg_double(as, args[15], "baseline_k", &a->baseline_k) < 0)
        goto fail;
    SARR(a->k_i, 16, "k_i", 1, 2, m, m);
    SARR(a->kp, 17, "kp", 0, 2, m, m);
    if (arg_double(as, args[18], "c1", &a->c1) < 0 || arg_double(as, args[19], "c2", &a->c2) < 0)
        goto fail;
    SARR(a->g, 20, "g", 0, 2, n, m);
    SARR(a->j_hat, 21, "j_hat", 0, 2, m, n);
    Py_ssize_t ctype;
    if (arg_int(as, args[22], "ctype", &ctype) < 0)
        goto fail;
    a->ctype = ctype;
    SARR(a->cvec1, 23, "cvec1", 0, 1, n, -1);
    SARR(a->cvec2, 24, "cvec2", 0, 1, n, -1);
    if (arg_double(as, args[25], "dt", &a->dt) < 0)
        goto fail;
    SARR(s->theta_next, 27, "theta_next", 1, 1, n, -1);
    SARR(s->omega, 28, "omega", 1, 1, n, -1);
    SARR(s->omega_prev, 29, "omega_prev", 1, 1, n, -1);
    SARR(s->e, 30, "e", 1, 1, m, -1);
    SARR(s->e_prev, 31, "e_prev", 1, 1, m, -1);
    SARR(a->k, 33, "k", 1, 2, m, m);
    SARR(a->z, 34, "z", 1, 1, n, -1);
    const double *xd, *xd_dot;
    SARR(xd, 35, "xd", 1, 1, m, -1);
    SARR(xd_dot, 36, "xd_dot", 1, 1, m, -1);
    s->xd = (double *)xd;
    s->xd_dot = (double *)xd_dot;
    a->xd = xd;
    a->xd_dot = xd_dot;
    SARR(s->qx, 37, "qx", 1, 1, n, -1);
    SARR(s->dev, 38, "dev", 1, 1, n, -1);
    if (arg_double(as, args[39], "dev_gain", &s->dev_gain) < 0)
        goto fail;
    SARR(s->qd, 40, "qd", 1, 1, n, -1);
    if (arg_bool(as, args[41], "shape", &s->shape) < 0)
        goto fail;
    SARR(s->prev, 42, "q_prev", 1, 1, n, -1);
    SARR(s->inv, 43, "inv_bound", 0, 1, n, -1);
    SARR(s->lo, 44, "q_lo", 0, 1, n, -1);
    SARR(s->hi, 45, "q_hi", 0, 1, n, -1);
    SARR(s->brake, 46, "brake", 0, 1, n, -1);
    if (!(v = arg_array(as, args[47], "samples", 0, 0, 2, -1, 2 * m, -1)))
        goto fail;
    s->samples = v->buf;
    s->sample_rows = dim(v, 0);
#undef SARR
    a->theta_next = s->theta_next;
    a->omega = s->omega;
    a->omega_prev = s->omega_prev;
    a->e = s->e;
    a->e_prev = s->e_prev;
    a->q_x = s->theta;
    a->first = 1;
    a->gamma_eff = 0.0;
    s->have_dev = 0;
    return (PyObject *)s;
fail:
    Py_DECREF(s);                             /* stepper_dealloc releases the buffers taken */
    return NULL;
}

static PyMethodDef methods[] = {
    {"cycle", (PyCFunction)(void (*)(void))py_cycle, METH_FASTCALL, cycle_doc},
    {"update", (PyCFunction)(void (*)(void))py_update, METH_FASTCALL, update_doc},
    {"jacobian", (PyCFunction)(void (*)(void))py_jacobian, METH_FASTCALL, jacobian_doc},
    {"gram", (PyCFunction)(void (*)(void))py_gram, METH_FASTCALL, gram_doc},
    {"observe", (PyCFunction)(void (*)(void))py_observe, METH_FASTCALL, observe_doc},
    {"eig_extremes_sym", (PyCFunction)(void (*)(void))py_eig_extremes_sym, METH_FASTCALL, eig_doc},
    {"det_small", (PyCFunction)(void (*)(void))py_det_small, METH_FASTCALL, det_doc},
    {"diagnose_cycle", (PyCFunction)(void (*)(void))py_diagnose_cycle, METH_FASTCALL, diagnose_doc},
    {"run_periodic", (PyCFunction)(void (*)(void))py_run_periodic, METH_FASTCALL, run_periodic_doc},
    {"shape_step", (PyCFunction)(void (*)(void))py_shape_step, METH_FASTCALL, shape_doc},
    {"stepper", (PyCFunction)(void (*)(void))py_stepper, METH_FASTCALL, stepper_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "rakcd.compiled._kernels",
    .m_doc = "The controller's kernels compiled ahead of time (C): cycle, update, jacobian, gram, observe,\n"
             "and rakc sim's whole run (run_periodic, diagnose_cycle, eig_extremes_sym, det_small). Arrays\n"
             "are C-contiguous float64 / int64 buffers; a wrong dtype, shape or index raises ValueError.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC PyInit__kernels(void)
{
    if (PyType_Ready(&StepperType) < 0)
        return NULL;
    PyObject *mod = PyModule_Create(&module);
    if (!mod)
        return NULL;
    if (PyModule_AddObject(mod, "EPS", PyFloat_FromDouble(LIE_EPS)) < 0
        || PyModule_AddObject(mod, "SERIES_BELOW", PyFloat_FromDouble(SERIES_BELOW)) < 0
        || PyModule_AddObject(mod, "TOL", PyFloat_FromDouble(JACOBI_TOL)) < 0
        || PyModule_AddIntConstant(mod, "MAX_SWEEPS", JACOBI_MAX_SWEEPS) < 0
        || PyModule_AddIntConstant(mod, "TASK_POSITION", TASK_POSITION) < 0
        || PyModule_AddIntConstant(mod, "TASK_ORIENTATION", TASK_ORIENTATION) < 0
        || PyModule_AddIntConstant(mod, "TASK_HEIGHT", TASK_HEIGHT) < 0
        || PyModule_AddIntConstant(mod, "TASK_JOINT", TASK_JOINT) < 0
        || PyModule_AddIntConstant(mod, "CRIT_NONE", CRIT_NONE) < 0
        || PyModule_AddIntConstant(mod, "CRIT_JOINT_LIMITS", CRIT_JOINT_LIMITS) < 0
        || PyModule_AddIntConstant(mod, "CRIT_MINIMAL_MOTION", CRIT_MINIMAL_MOTION) < 0
        || PyModule_AddIntConstant(mod, "UPDATE_MANIPULABILITY", UPDATE_MANIPULABILITY) < 0
        || PyModule_AddIntConstant(mod, "UPDATE_NONE", UPDATE_NONE) < 0
        || PyModule_AddIntConstant(mod, "UPDATE_JACOBIAN_ONLY", UPDATE_JACOBIAN_ONLY) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
