/* The tcp and the accelerometer: the specific force at a mounting (accelerometer.specific_force)
 * and the sensor record along a run (kinematics.forward, specific_force at the nominal and the
 * true mounting). */
#include <math.h>
#include "flexarm.h"

/* fl_specific_force given the sines and cosines of qa1 and phi = qa1 + qa2: the operations of
 * accelerometer.specific_force in its order (J qa'', then + J' qa', the mounting's terms,
 * + G_b, the rotation), so that the two agree to the bit. */
static inline void specific_force_at(const double *x, double a1, double a2, double s1, double c1, double phi,
                                     double s12, double c12, const double *p, const double *s, double *acc_x,
                                     double *acc_z)
{
    double l1 = FL_AT(p, L, 0), l2 = FL_AT(p, L, 1);
    double w1 = x[4], w = x[4] + x[5];
    /* P'' = J qa'' + J' qa' */
    double ax = ((l1 * c1 - l2 * s12) * a1 - l2 * s12 * a2) + (-l1 * s1 * (w1 * w1) - l2 * c12 * (w * w));
    double az = ((-l1 * s1 - l2 * c12) * a1 - l2 * c12 * a2) + (-l1 * c1 * (w1 * w1) + l2 * s12 * (w * w));
    double rx = s[S_RX], rz = s[S_RZ], sp, cp;
    if (rx != 0.0 || rz != 0.0) { /* the sensor point P + R(phi)^T r: tangential and centripetal terms */
        double alpha = a1 + a2;
        ax = ax + alpha * (-s12 * rx + c12 * rz) - (w * w) * (c12 * rx + s12 * rz);
        az = az + alpha * (-c12 * rx - s12 * rz) - (w * w) * (-s12 * rx + c12 * rz);
    }
    ax = ax + 0.0; /* + G_b = (0, g), as the reference adds it (-0.0 + 0.0 is 0.0) */
    az = az + s[S_G];
    if (s[S_DPHI] == 0.0) {
        sp = s12;
        cp = c12;
    } else {
        double ph = phi + s[S_DPHI];
        sp = sin(ph);
        cp = cos(ph);
    }
    *acc_x = cp * ax - sp * az;
    *acc_z = sp * ax + cp * az;
}

/* accelerometer.specific_force at the mounting s of the state x with arm accelerations a1, a2 */
void fl_specific_force(const double *x, double a1, double a2, const double *p, const double *s,
                       double *ax, double *az)
{
    double phi = x[0] + x[1];
    specific_force_at(x, a1, a2, sin(x[0]), cos(x[0]), phi, sin(phi), cos(phi), p, s, ax, az);
}

/* The tcp position and the specific force along a record of n samples (qa, qa_dot, qa_ddot:
 * (n, 2)), at the nominal mounting (acc) and at the true one s (acc_mount, written only when s
 * is not the nominal mounting). */
void fl_sensor_record(const double *qa, const double *qa_dot, const double *qa_ddot, int64_t n,
                      const double *p, const double *s, double *tcp, double *acc, double *acc_mount)
{
    double l1 = FL_AT(p, L, 0), l2 = FL_AT(p, L, 1);
    double nominal[N_SENSOR] = {0.0, 0.0, 0.0, 0.0};
    nominal[S_G] = s[S_G];
    int mounted = s[S_RX] != 0.0 || s[S_RZ] != 0.0 || s[S_DPHI] != 0.0;
    for (int64_t k = 0; k < n; k++) {
        double x[8] = {qa[2 * k], qa[2 * k + 1], 0.0, 0.0, qa_dot[2 * k], qa_dot[2 * k + 1], 0.0, 0.0};
        double phi = x[0] + x[1];
        double s1 = sin(x[0]), c1 = cos(x[0]), s12 = sin(phi), c12 = cos(phi);
        tcp[2 * k] = l1 * s1 + l2 * c12;
        tcp[2 * k + 1] = l1 * c1 - l2 * s12;
        specific_force_at(x, qa_ddot[2 * k], qa_ddot[2 * k + 1], s1, c1, phi, s12, c12, p, nominal, &acc[2 * k],
                          &acc[2 * k + 1]);
        if (mounted)
            specific_force_at(x, qa_ddot[2 * k], qa_ddot[2 * k + 1], s1, c1, phi, s12, c12, p, s,
                              &acc_mount[2 * k], &acc_mount[2 * k + 1]);
    }
}
