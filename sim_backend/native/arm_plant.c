/* The de-icing arm (railc_hil/model/deicing_arm.py) with viscous + Coulomb friction
 * (model/friction.py, exact sign), the sinusoidal disturbance (model/disturbance.py, with
 * phase) and the ZOH RK4 step of sim_backend/plant.py, in C.
 *
 * Python's Plant is the reference and this file mirrors it expression by expression, in the
 * same order of operations: built with -ffp-contract=off -fno-builtin (no fused multiply-add,
 * no sin/cos pairs merged into sincos) and calling the same libm, every value comes out as
 * Python computes it, bit for bit. The arm's derived constants (D22, the gravity terms, ...)
 * are computed once in Python and passed in, for the same reason.
 *
 * Errors are Python's: sin or cos of an infinite angle is math's ValueError ("math domain
 * error"), a zero divisor its ZeroDivisionError; the step then leaves the state untouched.
 */

#include <math.h>

#define ARM_PLANT_ABI 2
#define N 3

#define EXPORT __attribute__((visibility("default")))

enum { ARM_PLANT_OK = 0, ARM_PLANT_DOMAIN = 1, ARM_PLANT_ZERO_DIVISION = 2, ARM_PLANT_BAD_ARGS = 3 };

/* Mirrored by ctypes (sim_backend/native_plant.py, ArmPlantParams): change both, bump the ABI. */
typedef struct {
    double d11_m1, m2, m3, l1, l2, m3l2, d22, g2, g3; /* DeicingArm.integration_constants() */
    double viscous[N], coulomb[N];
    double amplitude[N], omega, phase;
    int friction_on, disturbance_on;
} ArmPlantParams;

/* The state vector: q[3], qdot[3], t, then tau[3], the torque held over the step. */
enum { STATE_T = 2 * N, STATE_TAU = 2 * N + 1, STATE_LEN = 3 * N + 1 };

/* One plant, everything a step needs, behind one pointer: a ctypes call costs about 0.16 us
 * with one pointer argument and 0.6 us with two pointers, a double and an int. */
typedef struct {
    ArmPlantParams params;
    double state[STATE_LEN];
    double dt;
    int substeps;
} ArmPlant;

EXPORT int arm_plant_abi(void) { return ARM_PLANT_ABI; }
EXPORT int arm_plant_size(void) { return (int)sizeof(ArmPlant); }
EXPORT int arm_plant_state_len(void) { return STATE_LEN; }

/* dx/dt = (qdot, DeicingArm.acceleration(q, qdot, u - friction(qdot))): Plant.step's rate(). */
static int rate(const ArmPlantParams *p, const double *x, const double *u, double *d)
{
    const double *v = x + N;
    double f[N];
    for (int j = 0; j < N; j++) {
        double c = p->coulomb[j];
        f[j] = p->friction_on ? u[j] - p->viscous[j] * v[j] - (v[j] > 0.0 ? c : (v[j] < 0.0 ? -c : 0.0)) : u[j];
    }
    if (isinf(x[1]))
        return ARM_PLANT_DOMAIN;
    double c2 = cos(x[1]);
    double s2 = sin(x[1]);
    double r2 = p->l1 + 0.5 * p->l2 * c2;
    double r3 = p->l1 + p->l2 * c2;
    double d11 = p->d11_m1 + p->m2 * r2 * r2 + p->m3 * r3 * r3;
    double d11_q2 = -p->l2 * s2 * (p->m2 * r2 + 2.0 * p->m3 * r3);
    double v1 = v[0];
    double v2 = v[1];
    double d23 = p->m3l2 * c2;
    double b2 = f[1] + 0.5 * d11_q2 * v1 * v1 - p->g2 * c2;
    double b3 = f[2] + p->m3l2 * s2 * v2 * v2 - p->g3;
    double det = p->d22 * p->m3 - d23 * d23;
    if (d11 == 0.0 || det == 0.0)
        return ARM_PLANT_ZERO_DIVISION;
    for (int j = 0; j < N; j++)
        d[j] = v[j];
    d[N] = (f[0] - d11_q2 * v1 * v2) / d11;
    d[N + 1] = (p->m3 * b2 - d23 * b3) / det;
    d[N + 2] = (p->d22 * b3 - d23 * b2) / det;
    return ARM_PLANT_OK;
}

/* u - f1(t): SinusoidalDisturbance.subtract for one stage time. */
static int disturbed(const ArmPlantParams *p, const double *tau, double t, double *u)
{
    double angle = p->omega * t + p->phase;
    if (isinf(angle))
        return ARM_PLANT_DOMAIN;
    double s = sin(angle);
    for (int j = 0; j < N; j++)
        u[j] = tau[j] - p->amplitude[j] * s;
    return ARM_PLANT_OK;
}

/* Advance ``state`` by dt under its tau with ``substeps`` classical RK4 steps (Plant.step). */
static int step(const ArmPlantParams *p, double *state, double dt, int substeps)
{
    if (substeps < 1)
        return ARM_PLANT_BAD_ARGS;
    const double *tau = state + STATE_TAU;
    double h = dt / substeps;
    double half = 0.5 * h;
    double k6 = h / 6.0;
    double t = state[STATE_T];
    double x[2 * N], xs[2 * N], d1[2 * N], d2[2 * N], d3[2 * N], d4[2 * N];
    double u0[N], um[N], u1[N];
    int rc;
    for (int i = 0; i < 2 * N; i++)
        x[i] = state[i];
    for (int s = 0; s < substeps; s++) {
        if (p->disturbance_on) {
            if ((rc = disturbed(p, tau, t, u0)) || (rc = disturbed(p, tau, t + half, um)) ||
                (rc = disturbed(p, tau, t + h, u1)))
                return rc;
        } else {
            for (int j = 0; j < N; j++)
                u0[j] = um[j] = u1[j] = tau[j];
        }
        if ((rc = rate(p, x, u0, d1)))
            return rc;
        for (int i = 0; i < 2 * N; i++)
            xs[i] = x[i] + half * d1[i];
        if ((rc = rate(p, xs, um, d2)))
            return rc;
        for (int i = 0; i < 2 * N; i++)
            xs[i] = x[i] + half * d2[i];
        if ((rc = rate(p, xs, um, d3)))
            return rc;
        for (int i = 0; i < 2 * N; i++)
            xs[i] = x[i] + h * d3[i];
        if ((rc = rate(p, xs, u1, d4)))
            return rc;
        for (int i = 0; i < 2 * N; i++)
            x[i] = x[i] + k6 * (d1[i] + 2.0 * (d2[i] + d3[i]) + d4[i]);
        t += h;
    }
    for (int i = 0; i < 2 * N; i++)
        state[i] = x[i];
    state[STATE_T] = t;
    return ARM_PLANT_OK;
}

/* The plant's state advanced by its dt under its tau (Plant.step). */
EXPORT int arm_plant_advance(ArmPlant *plant)
{
    return step(&plant->params, plant->state, plant->dt, plant->substeps);
}
