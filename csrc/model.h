/* The model's terms that several stages evaluate (the plant, the deflection ODE, the motor
 * reference): the joint spring (flexarm.dynamics.tau_s, spring_stiffness, tau_s_inverse) and
 * the motor friction (dynamics.motor_friction), static inline so that each caller inlines them. */
#ifndef FLEXARM_MODEL_H
#define FLEXARM_MODEL_H

#include <math.h>
#include "flexarm.h"

/* tanh(x) rounds to +-1 for |x| >= 20 (1 - tanh(20) = 8.5e-18, below half an ulp of 1). */
#define TANH_SATURATION 20.0
/* For |x| >= 40, sech(x) < 8.5e-18: the Stribeck factor mu_k + (1 - mu_k) sech is mu_k to
 * round-off of the friction torque. */
#define SECH_NEGLIGIBLE 40.0

static inline double fl_spring_terms(double dq, double k_low, double k3, double psi, double m0, double k_high)
{
    double a = fabs(dq);
    if (a <= psi)
        return k_low * dq + k3 * dq * dq * dq;
    return copysign(m0 + k_high * (a - psi), dq);
}

/* tau_s of joint i (dynamics.tau_s) */
static inline double fl_spring(double dq, const double *p, int i)
{
    return fl_spring_terms(dq, FL_AT(p, K_LOW, i), FL_AT(p, K3, i), FL_AT(p, PSI, i), FL_AT(p, M0, i),
                           FL_AT(p, K_HIGH, i));
}

/* d tau_s / d dq (dynamics.spring_stiffness, its operations in its order) */
static inline double fl_spring_slope(double dq, double k_low, double k3, double psi, double k_high)
{
    if (fabs(dq) <= psi)
        return k_low + 3.0 * k3 * (dq * dq);
    return k_high + 0.0 * dq;
}

/* dq with tau_s(dq) = tau (dynamics.tau_s_inverse, its operations in its order) */
static inline double fl_spring_inverse(double tau, double k_low, double k3, double psi, double m0, double k_high)
{
    double a = fabs(tau), cubic;
    if (a > m0)
        return copysign(psi + (a - m0) / k_high, tau);
    if (k3 > 0) {
        double p = k_low / k3;
        double r = sqrt(p / 3.0);
        cubic = 2.0 * r * sinh(asinh(1.5 * tau / (k3 * r * p)) / 3.0);
    } else {
        cubic = tau / k_low;
    }
    return cubic - (k_low * cubic + k3 * pow(cubic, 3.0) - tau) / (k_low + 3.0 * k3 * (cubic * cubic));
}

static inline double fl_sech(double x)
{
    double e = exp(-fabs(x));
    return 2.0 * e / (1.0 + e * e);
}

/* tanh(x), without the call where it is +-1 in floating point */
static inline double fl_coulomb(double x)
{
    if (fabs(x) < TANH_SATURATION)
        return tanh(x);
    return copysign(1.0, x);
}

/* f_m of joint i, arm side (dynamics.motor_friction) */
static inline double fl_friction(double qm_dot, const double *p, int i)
{
    double mu = FL_AT(p, MU_K, i);
    double y = FL_AT(p, BETA, i) * qm_dot;
    double stribeck = fabs(y) < SECH_NEGLIGIBLE ? mu + (1.0 - mu) * fl_sech(y) : mu;
    return FL_AT(p, ETA, i) * (FL_AT(p, F_D, i) * qm_dot
                               + FL_AT(p, F_C, i) * stribeck * fl_coulomb(FL_AT(p, ALPHA, i) * qm_dot));
}

#endif
