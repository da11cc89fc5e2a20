/* flexarm's compiled kernels: the packed layouts (the single definition; module.c exports
 * them to Python as module constants, flexarm._kernel takes them from there), the constants
 * of the integration and of the filter, and the functions each stage offers the others.
 *
 * Every formula is written with the operations, in the order, of the model's readable code
 * (flexarm.dynamics, .effects, .kinematics, .accelerometer, .controllers): compiled with
 * -ffp-contract=off and without -ffast-math, each operation is one IEEE operation.
 *
 * Arrays are C-contiguous float64; a packed robot p is its (N_ROBOT, 2) array row by row,
 * so that row r, joint i is p[2 r + i] (FL_AT). */
#ifndef FLEXARM_H
#define FLEXARM_H

#include <stdint.h>

/* -- packed robot: rows of a (N_ROBOT, 2) array, one column per joint -------------------------
 * Row ARM holds the arm constants in pairs: (a, b), then row ARM+1 (c, g m2 xi2),
 * ARM+2 (g (m1 xi1 + m2 l1), 0); row INV_INERTIA 1 / (jm eta^2), the motor's inverse inertia,
 * arm side. */
enum {
    ETA, JM, K_LOW, K_HIGH, PSI, K3, M0, D, F_D, F_C, MU_K, BETA, ALPHA, L, KP, KI, KD, ARM,
    INV_INERTIA = ARM + 3,
    N_ROBOT
};
#define FL_AT(p, row, i) ((p)[2 * (row) + (i)])

/* -- packed effects: slots of a flat array ---------------------------------------------------- */
enum {
    /* the ripple's four terms (load-dependent, then the three harmonics) in consecutive slots */
    RIPPLE_ON, A_C, A_T1, A_T2, A_T3, C_RIP, T_1, T_2, T_3, PHI_C, PHI_T1, PHI_T2, PHI_T3,
    RESOLVER_ON, A_R1, A_R2, PHI_R2,
    CHIRP_ON, A_MD1, A_MD2, F0, F1, T_END,
    FORCE_ON, FX, FZ, T_ON, T_OFF,
    /* the ripple as harmonics of one base angle: sin(n b qm + phi) from sin/cos(b qm) */
    RIPPLE_HARMONIC, RIPPLE_BASE, N_C, N_T1, N_T2, N_T3,
    /* A sin(n th + phi) = (A cos phi) sin(n th) + (A sin phi) cos(n th): the weights per term */
    W_SIN_C, W_SIN_T1, W_SIN_T2, W_SIN_T3, W_COS_C, W_COS_T1, W_COS_T2, W_COS_T3,
    COS_PHI_R2, SIN_PHI_R2,
    N_EFFECTS
};

/* -- the recorded signals: rows of closed_loop's output, shape (N_OUT, n, 2) ------------------
 * (the last three: the ground truth of the effects, as added into qm_meas and u_m) */
enum { QA, QA_DOT, QA_DDOT, QM, QM_MEAS, TAU_M, U_M, QM_RESOLVER, TAU_RIPPLE, TAU_CHIRP, N_OUT };
/* out[row, k, i] of a record of n samples */
#define FL_OUT(out, n, row, k, i) ((out)[((row) * (n) + (k)) * 2 + (i)])

/* -- PID state, shape (2, 2): the error sum and the previous error per joint ------------------ */
enum { E_SUM, E_PREV };

/* status codes of observe and closed_loop */
enum { OK, NON_FINITE, DEFLECTION };

/* -- the accelerometer (packed by flexarm._kernel.pack_sensor): its true mounting and gravity - */
enum { S_RX, S_RZ, S_DPHI, S_G, N_SENSOR };
/* columns of the per-sample measurement inputs noise (n, 6) of the plant for an external
 * controller: motor-angle noise (2, rad), accelerometer offset (2, m/s^2) and noise (2, m/s^2) */
enum { QM_NOISE = 0, ACC_OFFSET = 2, ACC_NOISE = 4, N_NOISE = 6 };
/* columns of its measurement record meas (n, 4): qm_meas (2, rad), acc_meas (2, m/s^2) */
enum { MEAS_QM = 0, MEAS_ACC = 2, N_MEAS = 4 };

/* -- packed filter settings: slots of a flat array -------------------------------------------- */
enum {
    EKF_R_QM, EKF_R_ACC, EKF_Q_TORQUE, EKF_Q_TORQUE_REL, EKF_Q_ARM, EKF_G, EKF_JM_ETA1, EKF_JM_ETA2,
    EKF_Q_OFFSET, EKF_Q_DISTURBANCE,
    N_EKF
};

/* Deflections beyond this [rad] are far outside any physical value (the nominal springs reach
 * a few mrad at full load; 0.1 rad would need ~1e5 N m): the run has diverged. */
#define MAX_DEFLECTION 0.1

/* RK4 steps of a sample where a motor's friction switches, per step elsewhere. Measured worst
 * tcp error at the default step (1/3 ms, refined to 42 us): 0.21 um (benchmarks/RESULTS.md). */
#define REFINE 8

/* A sample is refined when tanh(alpha qm') of a joint with Coulomb friction changes by more
 * than this over it (its range is -1..1). Rest with measurement noise moves it by < 0.1; a
 * reversal under load by ~2. Measured: 0.25 and 1.0 give the same worst error within 30 %. */
#define FRICTION_SWITCH 0.5

/* Finite-difference steps of the filter's Jacobians: angles [rad], rates [rad/s], motor torque
 * [N m], arm accelerations [rad/s^2] and the mounting position [m] (flexarm._kernel explains
 * them); RK4 steps of the transition matrix of the linearised dynamics over one sample. */
#define FD_ANGLE 1e-8
#define FD_RATE 1e-6
#define FD_TORQUE 1e-4
#define FD_ACCEL 1e-3
#define FD_MOUNT 1e-6
#define EKF_PHI_STEPS 8

/* -- plant.c: the model's terms and the right-hand side ---------------------------------------- */
/* the angles of a state the right-hand side needs, with their sines and cosines:
 * (qa1, s, c, qa2, s, c, th1, s, c, th2, s, c), th_i the ripple's base angles (else 0) */
enum { N_ANGLES = 12 };
double fl_ripple_torque(double qm, double s1, double c1, double tau_m, const double *e);
double fl_resolver_error(double qm, const double *e);
double fl_chirp_sine(double t, const double *e);
/* u_m of one joint; ripple and disturbance (may be NULL) receive the two terms it adds */
double fl_applied_parts(double qm, double s_base, double c_base, double tau_m, double chirp, double a_md,
                        const double *e, double *ripple, double *disturbance);
int fl_force_active(double t, const double *e);
void fl_rotated(double s, double c, double d, double *s_out, double *c_out);
void fl_angles(const double *x, const double *p, const double *e, double *a);
void fl_angles_near(const double *xs, const double *a0, const double *p, const double *e, double *a);
void fl_rhs(const double *x, const double *trig, double u1, double u2, double chirp, int force,
            const double *p, const double *e, double *xd);

/* -- loop.c: integration, the sampled loop, the plant interface -------------------------------- */
int fl_interval(const double *x, const double *trig, double u1, double u2, double t0, double ts,
                int64_t n_sub, double chirp, const double *k1, const double *p, const double *e, double *x_end);
int fl_rk4_interval(double *x, const double *tau_m, double t0, double ts, int64_t n_sub,
                    const double *p, const double *e);
int fl_observe(const double *x, int64_t k, const double *noise, int64_t noise_cols, const double *p,
               const double *e, double *out, int64_t n);
int fl_plant_sample(double *x, double u1, double u2, int64_t k, double ts, int64_t n_sub,
                    const double *p, const double *e, double *out, int64_t n);
double fl_pid(int64_t k, double err, double tau_ffw, double ts, double kp, double ki, double kd,
              double *state, int i);
void fl_closed_loop(const double *p, const double *e, const double *qm_ref, const double *tau_ffw,
                    const double *qm_noise, const double *x0, double ts, int64_t n_sub, int64_t n,
                    double *out, int64_t *status, int64_t *k_fail, double *x, int64_t *refined);
int fl_measure(const double *x, int64_t k, double ts, const double *noise, const double *p, const double *e,
               const double *s, double *out, int64_t n, double *meas);

/* -- sensor.c: the tcp and the accelerometer --------------------------------------------------- */
void fl_specific_force(const double *x, double a1, double a2, const double *p, const double *s,
                       double *ax, double *az);
void fl_sensor_record(const double *qa, const double *qa_dot, const double *qa_ddot, int64_t n,
                      const double *p, const double *s, double *tcp, double *acc, double *acc_mount);

/* -- prepare.c: the preparation's passes -------------------------------------------------------- */
void fl_inverse_kinematics_taylor(const double *P, int64_t n, int64_t order, double l1, double l2, double sign,
                                  double min_manipulability, double *qa, int64_t *unreachable,
                                  int64_t *singular, int *wraps);
void fl_motor_reference(const double *qa, const double *dq, const double *tau_arm, int64_t n, const double *p,
                        double *qm_ref, double *qm_ref_dot, double *tau_ffw);
void fl_arm_torque_derivatives(const double *qa, int64_t n, const double *p, double *out);
void fl_time_law(const double *tau, int64_t n, const double *law, int64_t n_coef, const double *duration_powers,
                 double *out);
void fl_line_coefficients(const double *t, int64_t n, double t0, double duration, const double *a, const double *b,
                          const double *law, int64_t n_coef, const double *duration_powers,
                          const double *inv_factorial, double *out);
void fl_jet_derivatives(const double *c, int64_t m, int64_t n, const double *factorials, double *out);
void fl_jet_sin_cos(const double *u, int64_t m, int64_t n, double *s, double *c);
/* the time law's derivatives 0..FL_LAW_ORDER (paths.ORDER) */
#define FL_LAW_ORDER 4

/* -- deflection.c: the feed-forward's deflection ODE -------------------------------------------- */
void fl_deflection_ode(const double *tau, const double *tau_dot, int64_t n, const double *p, double ts,
                       int64_t n_sub, double *out, double *work);
/* the doubles of fl_deflection_ode's work */
#define FL_DEFLECTION_WORK(n_sub) (6 * (2 * (n_sub) + 1))

/* -- filter.c: the estimators' passes ------------------------------------------------------------ */
typedef struct {
    const double *p, *e, *settings, *qm_meas, *acc_meas, *tau_m, *x0, *p0, *jw;
    double ts;
    int64_t n_sub, idm, ib, im, ir, n, nx, npar;
    int store;
    double *xs, *xps, *Ps, *Pps, *Phis, *white, *score_cov;
} fl_filter_args;
/* 0, or -1 when out of memory */
int fl_filter_pass(const fl_filter_args *a, double *logdet, int64_t *k_fail);
void fl_filter_dynamics(const double *x, const double *tau_m, int64_t nd, int64_t idm, const double *p,
                        const double *e, double *xd);
void fl_filter_sensor(const double *kin, const double *x, int64_t ib, int64_t im, const double *p, double *sensor,
                      double *out);
double fl_filter_resolver(const double *x, int64_t ir, const double *p, int i);
/* the sample at which a prior covariance was not positive definite, n, or -1 when out of memory */
int64_t fl_rts_pass(const double *xs, const double *xps, const double *Ps, const double *Pps, const double *Phis,
                    int64_t n, int64_t nx, int64_t nd, double *xm, double *Pm);

#endif
