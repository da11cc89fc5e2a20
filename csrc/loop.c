/* The sampled loop: the RK4 interval between samples (split where the tcp force switches,
 * refined where a motor's Coulomb friction switches), observe, the PID, the closed loop, and
 * the sample of the plant for a controller outside the kernel. */
#include <math.h>
#include <string.h>
#include "flexarm.h"
#include "model.h"

/* x + a k for 8 states */
static inline void axpy(const double *x, double a, const double *k, double *out)
{
    for (int j = 0; j < 8; j++)
        out[j] = x[j] + a * k[j];
}

/* whether a motor's Coulomb friction switched between two states (FRICTION_SWITCH) */
static int friction_switched(const double *x_start, const double *x_end, const double *p)
{
    for (int i = 0; i < 2; i++) {
        if (FL_AT(p, F_C, i) != 0.0) {
            double a = FL_AT(p, ALPHA, i) * FL_AT(p, ETA, i);
            if (fabs(fl_coulomb(a * x_end[6 + i]) - fl_coulomb(a * x_start[6 + i])) > FRICTION_SWITCH)
                return 1;
        }
    }
    return 0;
}

/* The state at t0 + ts into x_end, and whether the interval was refined: n_sub classical RK4
 * steps from x at t0 (step s from t0 + s h to t0 + (s + 1) h, split where the tcp force
 * switches), redone with REFINE * n_sub steps if a motor's friction switched. trig = fl_angles
 * of x (every stage's sines and cosines are rotated from them), k1 = x' at (x, t0) (the first
 * stage of the first step), chirp = the chirp's sine at t0. x and x_end may be the same. */
int fl_interval(const double *x, const double *trig, double u1, double u2, double t0, double ts,
                int64_t n_sub, double chirp, const double *k1, const double *p, const double *e, double *x_end)
{
    double x_start[8], xe[8], xs[8], k[8], acc[8], a[N_ANGLES];
    int64_t m = n_sub;
    memcpy(x_start, x, sizeof x_start);
    for (;;) {
        double h = ts / (double)m, chirp_0 = chirp, t = t0;
        int have_k1 = 1;
        int64_t s = 0;
        memcpy(xe, x_start, sizeof xe);
        while (s < m) {
            double t_stop = t0 + (double)(s + 1) * h, stop = t_stop;
            if (e[FORCE_ON] != 0.0) {
                if (t < e[T_ON] && e[T_ON] < stop)
                    stop = e[T_ON];
                if (t < e[T_OFF] && e[T_OFF] < stop)
                    stop = e[T_OFF];
            }
            /* one classical RK4 step from t to stop, chirp_0 = the chirp's sine at t: the tcp
             * force decided at the step's midpoint (steps never straddle a switch) */
            double hs = stop - t, tm = t + 0.5 * hs;
            int force = fl_force_active(tm, e);
            double chirp_m = fl_chirp_sine(tm, e), chirp_1 = fl_chirp_sine(stop, e);
            memcpy(k, k1, sizeof k);
            memcpy(acc, k1, sizeof acc);
            for (int stage = have_k1 ? 1 : 0; stage < 4; stage++) {
                double c_s;
                if (stage == 0) {
                    memcpy(xs, xe, sizeof xs);
                    c_s = chirp_0;
                } else {
                    axpy(xe, stage < 3 ? 0.5 * hs : hs, k, xs);
                    c_s = stage < 3 ? chirp_m : chirp_1;
                }
                fl_angles_near(xs, trig, p, e, a);
                fl_rhs(xs, a, u1, u2, c_s, force, p, e, k);
                if (stage == 0)
                    memcpy(acc, k, sizeof acc);
                else
                    axpy(acc, stage < 3 ? 2.0 : 1.0, k, acc);
            }
            axpy(xe, hs / 6.0, acc, xe);
            chirp_0 = chirp_1;
            have_k1 = 0;
            if (stop == t_stop)
                s += 1;
            t = stop;
        }
        if (m != n_sub || !friction_switched(x_start, xe, p)) {
            memcpy(x_end, xe, sizeof xe);
            return m != n_sub;
        }
        m = n_sub * REFINE;
    }
}

/* Advance x in place from t0 over one sample period ts under the held torques tau_m;
 * whether the interval was refined. */
int fl_rk4_interval(double *x, const double *tau_m, double t0, double ts, int64_t n_sub,
                    const double *p, const double *e)
{
    double trig[N_ANGLES], k1[8];
    fl_angles(x, p, e, trig);
    double chirp = fl_chirp_sine(t0, e);
    fl_rhs(x, trig, tau_m[0], tau_m[1], chirp, fl_force_active(t0, e), p, e, k1);
    return fl_interval(x, trig, tau_m[0], tau_m[1], t0, ts, n_sub, chirp, k1, p, e, x);
}

/* Check the state at sample k and record its motor angles out[QM, k], out[QM_MEAS, k] and the
 * resolver ripple in the measurement out[QM_RESOLVER, k] (0 when off); noise[k, 0:2] (a row of
 * noise_cols) is the motor angles' noise. OK, or NON_FINITE / DEFLECTION (then nothing is
 * recorded): the run has diverged. */
int fl_observe(const double *x, int64_t k, const double *noise, int64_t noise_cols, const double *p,
               const double *e, double *out, int64_t n)
{
    for (int i = 0; i < 2; i++) {
        if (!(isfinite(x[i]) && isfinite(x[2 + i]) && isfinite(x[4 + i]) && isfinite(x[6 + i])))
            return NON_FINITE;
        if (fabs(x[i] - x[2 + i]) > MAX_DEFLECTION)
            return DEFLECTION;
    }
    for (int i = 0; i < 2; i++) {
        double qm = FL_AT(p, ETA, i) * x[2 + i];
        double meas = qm + noise[k * noise_cols + i];
        double resolver = 0.0;
        if (e[RESOLVER_ON] != 0.0) {
            resolver = fl_resolver_error(qm, e);
            meas += resolver;
        }
        FL_OUT(out, n, QM, k, i) = qm;
        FL_OUT(out, n, QM_MEAS, k, i) = meas;
        FL_OUT(out, n, QM_RESOLVER, k, i) = resolver;
    }
    return OK;
}

/* Record sample k under the commanded torques u1, u2, then advance x (in place) to sample
 * k + 1 (the last sample, k = n - 1, is recorded, not advanced); whether it was refined. */
int fl_plant_sample(double *x, double u1, double u2, int64_t k, double ts, int64_t n_sub,
                    const double *p, const double *e, double *out, int64_t n)
{
    double t = (double)k * ts, trig[N_ANGLES], xd[8];
    double chirp = fl_chirp_sine(t, e);
    fl_angles(x, p, e, trig);
    fl_rhs(x, trig, u1, u2, chirp, fl_force_active(t, e), p, e, xd); /* at the sample: the first RK4 stage too */
    for (int i = 0; i < 2; i++) {
        double u = i == 0 ? u1 : u2;
        FL_OUT(out, n, TAU_M, k, i) = u;
        FL_OUT(out, n, U_M, k, i) = fl_applied_parts(FL_AT(p, ETA, i) * x[2 + i], trig[7 + 3 * i], trig[8 + 3 * i],
                                                     u, chirp, e[A_MD1 + i], e, &FL_OUT(out, n, TAU_RIPPLE, k, i),
                                                     &FL_OUT(out, n, TAU_CHIRP, k, i));
        FL_OUT(out, n, QA, k, i) = x[i];
        FL_OUT(out, n, QA_DOT, k, i) = x[4 + i];
        FL_OUT(out, n, QA_DDOT, k, i) = xd[4 + i];
    }
    if (k + 1 < n)
        return fl_interval(x, trig, u1, u2, t, ts, n_sub, chirp, xd, p, e, x);
    return 0;
}

/* The PID of joint i at sample k for the error err = qm_ref - qm_meas (controllers.Pid);
 * state (2, 2): state[E_SUM, i], state[E_PREV, i], updated; zero before sample 0. */
double fl_pid(int64_t k, double err, double tau_ffw, double ts, double kp, double ki, double kd,
              double *state, int i)
{
    if (k == 0)
        state[2 * E_PREV + i] = err;
    state[2 * E_SUM + i] += err;
    double tau = tau_ffw + kp * err + ki * state[2 * E_SUM + i] * ts + kd * (err - state[2 * E_PREV + i]) / ts;
    state[2 * E_PREV + i] = err;
    return tau;
}

/* The sampled closed loop over n samples (out zeroed by the caller): the status, the sample
 * at which it stopped (n if it completed), the state there (x) and the refined periods. */
void fl_closed_loop(const double *p, const double *e, const double *qm_ref, const double *tau_ffw,
                    const double *qm_noise, const double *x0, double ts, int64_t n_sub, int64_t n,
                    double *out, int64_t *status, int64_t *k_fail, double *x, int64_t *refined)
{
    double state[4] = {0.0, 0.0, 0.0, 0.0};
    memcpy(x, x0, 8 * sizeof(double));
    *refined = 0;
    for (int64_t k = 0; k < n; k++) {
        int st = fl_observe(x, k, qm_noise, 2, p, e, out, n);
        if (st != OK) {
            *status = st;
            *k_fail = k;
            return;
        }
        double u1 = fl_pid(k, qm_ref[2 * k] - FL_OUT(out, n, QM_MEAS, k, 0), tau_ffw[2 * k], ts,
                           FL_AT(p, KP, 0), FL_AT(p, KI, 0), FL_AT(p, KD, 0), state, 0);
        double u2 = fl_pid(k, qm_ref[2 * k + 1] - FL_OUT(out, n, QM_MEAS, k, 1), tau_ffw[2 * k + 1], ts,
                           FL_AT(p, KP, 1), FL_AT(p, KI, 1), FL_AT(p, KD, 1), state, 1);
        *refined += fl_plant_sample(x, u1, u2, k, ts, n_sub, p, e, out, n);
    }
    *status = OK;
    *k_fail = n;
}

/* fl_observe of sample k and the accelerometer reading, into meas[k]; the status. noise (n, 6):
 * the columns QM_NOISE, ACC_OFFSET, ACC_NOISE; s the packed sensor. */
int fl_measure(const double *x, int64_t k, double ts, const double *noise, const double *p, const double *e,
               const double *s, double *out, int64_t n, double *meas)
{
    int status = fl_observe(x, k, noise + QM_NOISE, N_NOISE, p, e, out, n);
    if (status != OK)
        return status;
    /* the arm rows of x' do not depend on the motor torques (nor on the chirp): zero for the
     * torques of sample k, which the controller computes from these measurements */
    double t = (double)k * ts, trig[N_ANGLES], xd[8], acc_x, acc_z;
    fl_angles(x, p, e, trig);
    fl_rhs(x, trig, 0.0, 0.0, 0.0, fl_force_active(t, e), p, e, xd);
    fl_specific_force(x, xd[4], xd[5], p, s, &acc_x, &acc_z);
    const double *nz = noise + k * N_NOISE;
    meas[k * N_MEAS + MEAS_QM] = FL_OUT(out, n, QM_MEAS, k, 0);
    meas[k * N_MEAS + MEAS_QM + 1] = FL_OUT(out, n, QM_MEAS, k, 1);
    meas[k * N_MEAS + MEAS_ACC] = acc_x + nz[ACC_OFFSET] + nz[ACC_NOISE];
    meas[k * N_MEAS + MEAS_ACC + 1] = acc_z + nz[ACC_OFFSET + 1] + nz[ACC_NOISE + 1];
    return OK;
}
