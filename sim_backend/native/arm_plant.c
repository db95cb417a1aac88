/* The de-icing arm (railc_hil/model/deicing_arm.py) with viscous + Coulomb friction
 * (eq. (29), model/friction.py's coefficients), the disturbance's sum of sinusoids and steps
 * (model/disturbance.py, the terms acting in the pass) and the ZOH RK4 step of sim_backend/plant.py (its Coulomb
 * crossings located inside a step and its stuck joints held, as there), in C.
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
#include <stddef.h>

#define ARM_PLANT_ABI 5
/* MAX_TERMS of railc_hil/model/disturbance.py */
#define MAX_TERMS 8
/* CROSSING_BISECTIONS and MAX_CROSSINGS of sim_backend/plant.py */
#define CROSSING_BISECTIONS 30
#define MAX_CROSSINGS 8
#define N 3

#define EXPORT __attribute__((visibility("default")))

enum { TERM_SINUSOID = 0, TERM_STEP = 1 };
enum { ARM_PLANT_OK = 0, ARM_PLANT_DOMAIN = 1, ARM_PLANT_ZERO_DIVISION = 2, ARM_PLANT_BAD_ARGS = 3 };

/* Mirrored by ctypes (sim_backend/native_plant.py, ArmPlantParams): change both, bump the ABI. */
typedef struct {
    double d11_m1, m2, m3, l1, l2, m3l2, d22, g2, g3; /* DeicingArm.integration_constants() */
    double viscous[N], coulomb[N];
    /* the disturbance's terms acting now, n_terms of them: a sinusoid amplitude sin(omega t + phase)
     * or a step of amplitude from ``time`` on, per joint */
    double amplitude[MAX_TERMS][N], omega[MAX_TERMS][N], phase[MAX_TERMS][N], time[MAX_TERMS];
    int kind[MAX_TERMS];
    int n_terms, friction_on;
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
EXPORT int arm_plant_max_terms(void) { return MAX_TERMS; }

/* d = (qdot, DeicingArm.acceleration(q, qdot, f)): f is every force but C and G. */
static int acceleration(const ArmPlantParams *p, const double *x, const double *f, double *d)
{
    const double *v = x + N;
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

/* d with the joints whose sign is 0 held (_held of sim_backend/plant.py, operation for
 * operation): a unit force on each held joint gives its column of D^-1, the holding forces
 * solve the held rows by elimination without pivoting, the held accelerations are then 0.
 * A zero pivot (a column lost to rounding in a blown-up state) is Python's ZeroDivisionError. */
static int held_acceleration(const ArmPlantParams *p, const double *x, const double *f, const double *sgn,
                             double *d)
{
    int held[N], k = 0, rc;
    for (int j = 0; j < N; j++)
        if (sgn[j] == 0.0)
            held[k++] = j;
    double a0[2 * N], pushed[N], out[2 * N], columns[N][N], m[N][N + 1], sol[N];
    if ((rc = acceleration(p, x, f, a0)))
        return rc;
    for (int c = 0; c < k; c++) {
        for (int j = 0; j < N; j++)
            pushed[j] = f[j];
        pushed[held[c]] += 1.0;
        if ((rc = acceleration(p, x, pushed, out)))
            return rc;
        for (int r = 0; r < N; r++)
            columns[c][r] = out[N + r] - a0[N + r];
    }
    for (int i = 0; i < k; i++) {
        for (int c = 0; c < k; c++)
            m[i][c] = columns[c][held[i]];
        m[i][k] = -a0[N + held[i]];
    }
    for (int i = 0; i < k; i++)
        for (int r = i + 1; r < k; r++) {
            if (m[i][i] == 0.0)
                return ARM_PLANT_ZERO_DIVISION;
            double ratio = m[r][i] / m[i][i];
            for (int c = 0; c <= k; c++)
                m[r][c] = m[r][c] - ratio * m[i][c];
        }
    for (int i = k - 1; i >= 0; i--) {
        double sum = 0.0;
        for (int c = i + 1; c < k; c++)
            sum += m[i][c] * sol[c];
        if (m[i][i] == 0.0)
            return ARM_PLANT_ZERO_DIVISION;
        sol[i] = (m[i][k] - sum) / m[i][i];
    }
    for (int j = 0; j < N; j++) {
        d[j] = x[N + j];
        d[N + j] = a0[N + j];
    }
    for (int c = 0; c < k; c++)
        for (int j = 0; j < N; j++)
            d[N + j] = d[N + j] + sol[c] * columns[c][j];
    for (int c = 0; c < k; c++)
        d[N + held[c]] = 0.0;
    return ARM_PLANT_OK;
}

/* dx/dt under u: _CoulombStep.rate(), the Coulomb signs fixed to ``sgn`` (0: a held joint);
 * NULL only without friction (Plant.step's frictionless rate). */
static int rate(const ArmPlantParams *p, const double *x, const double *u, const double *sgn, double *d)
{
    const double *v = x + N;
    double f[N];
    int any_held = 0;
    if (!p->friction_on)
        return acceleration(p, x, u, d);
    for (int j = 0; j < N; j++) {
        double c = p->coulomb[j];
        f[j] = u[j] - p->viscous[j] * v[j] - (sgn[j] > 0.0 ? c : (sgn[j] < 0.0 ? -c : 0.0));
        any_held |= sgn[j] == 0.0;
    }
    return any_held ? held_acceleration(p, x, f, sgn, d) : acceleration(p, x, f, d);
}

/* u - f1(t): Disturbance.subtract for one stage time, term after term (Sinusoid.subtract, Step.subtract). */
static int disturbed(const ArmPlantParams *p, const double *tau, double t, double *u)
{
    for (int j = 0; j < N; j++)
        u[j] = tau[j];
    for (int k = 0; k < p->n_terms; k++) {
        if (p->kind[k] == TERM_STEP) {
            if (t >= p->time[k])
                for (int j = 0; j < N; j++)
                    u[j] = u[j] - p->amplitude[k][j];
            continue;
        }
        for (int j = 0; j < N; j++) {
            double angle = p->omega[k][j] * t + p->phase[k][j];
            if (isinf(angle))
                return ARM_PLANT_DOMAIN;
            u[j] = u[j] - p->amplitude[k][j] * sin(angle);
        }
    }
    return ARM_PLANT_OK;
}

/* u at a step's start, middle and end (Plant.step's stage_inputs). */
static int stage_inputs(const ArmPlantParams *p, const double *tau, double t, double h, double u[3][N])
{
    int rc;
    if (p->n_terms > 0) {
        double half = 0.5 * h;
        if ((rc = disturbed(p, tau, t, u[0])) || (rc = disturbed(p, tau, t + half, u[1])) ||
            (rc = disturbed(p, tau, t + h, u[2])))
            return rc;
    } else {
        for (int j = 0; j < N; j++)
            u[0][j] = u[1][j] = u[2][j] = tau[j];
    }
    return ARM_PLANT_OK;
}

/* One classical RK4 step of length h from x into out (_rk4), Coulomb signs ``sgn``. */
static int rk4(const ArmPlantParams *p, const double *x, double u[3][N], double h, const double *sgn, double *out)
{
    double half = 0.5 * h;
    double k6 = h / 6.0;
    double xs[2 * N], d1[2 * N], d2[2 * N], d3[2 * N], d4[2 * N];
    int rc;
    if ((rc = rate(p, x, u[0], sgn, d1)))
        return rc;
    for (int i = 0; i < 2 * N; i++)
        xs[i] = x[i] + half * d1[i];
    if ((rc = rate(p, xs, u[1], sgn, d2)))
        return rc;
    for (int i = 0; i < 2 * N; i++)
        xs[i] = x[i] + half * d2[i];
    if ((rc = rate(p, xs, u[1], sgn, d3)))
        return rc;
    for (int i = 0; i < 2 * N; i++)
        xs[i] = x[i] + h * d3[i];
    if ((rc = rate(p, xs, u[2], sgn, d4)))
        return rc;
    for (int i = 0; i < 2 * N; i++)
        out[i] = x[i] + k6 * (d1[i] + 2.0 * (d2[i] + d3[i]) + d4[i]);
    return ARM_PLANT_OK;
}

/* Does a velocity of y have the opposite sign of its joint's Coulomb sign? */
static int crossed(const double *y, const double *s)
{
    for (int j = 0; j < N; j++)
        if (y[N + j] * s[j] < 0.0)
            return 1;
    return 0;
}

/* _CoulombStep.directions: the Coulomb signs for the next segment into s, 0 for a joint that
 * sticks; joints at rest decided in turn given the others' current decision, in rounds until
 * none changes (at most N). */
static int directions(const ArmPlantParams *p, const double *x, const double *u0, double *s)
{
    double d[2 * N], before[N];
    int rest[N], rc;
    for (int j = 0; j < N; j++) {
        s[j] = x[N + j] > 0.0 ? 1.0 : (x[N + j] < 0.0 ? -1.0 : 0.0);
        rest[j] = s[j] == 0.0;
    }
    for (int round = 0; round < N; round++) {
        int changed = 0;
        for (int j = 0; j < N; j++)
            before[j] = s[j];
        for (int j = 0; j < N; j++) {
            if (!rest[j])
                continue;
            s[j] = 1.0;
            if ((rc = rate(p, x, u0, s, d)))
                return rc;
            if (d[N + j] > 0.0)
                continue;
            s[j] = -1.0;
            if ((rc = rate(p, x, u0, s, d)))
                return rc;
            if (d[N + j] < 0.0)
                continue;
            s[j] = 0.0;
        }
        for (int j = 0; j < N; j++)
            changed |= s[j] != before[j];
        if (!changed)
            break;
    }
    return ARM_PLANT_OK;
}

/* One RK4 step of length h from x (in place) across velocity sign changes: _CoulombStep.__call__. */
static int coulomb_step(const ArmPlantParams *p, const double *tau, double *x, double t, double h)
{
    double u[3][N], um[3][N], s[N], end[2 * N], y[2 * N], at_lo[2 * N], at_hi[2 * N];
    int rc;
    for (int e = 0; e < MAX_CROSSINGS; e++) {
        if ((rc = stage_inputs(p, tau, t, h, u)) || (rc = directions(p, x, u[0], s)))
            return rc;
        if ((rc = rk4(p, x, u, h, s, end)))
            return rc;
        if (!crossed(end, s)) {
            for (int i = 0; i < 2 * N; i++)
                x[i] = end[i];
            return ARM_PLANT_OK;
        }
        double lo = 0.0, hi = h;
        for (int i = 0; i < 2 * N; i++) {
            at_lo[i] = x[i];
            at_hi[i] = end[i];
        }
        for (int b = 0; b < CROSSING_BISECTIONS; b++) {
            double mid = 0.5 * (lo + hi);
            if ((rc = stage_inputs(p, tau, t, mid, um)) || (rc = rk4(p, x, um, mid, s, y)))
                return rc;
            double *into = crossed(y, s) ? at_hi : at_lo;
            if (into == at_hi)
                hi = mid;
            else
                lo = mid;
            for (int i = 0; i < 2 * N; i++)
                into[i] = y[i];
        }
        for (int i = 0; i < 2 * N; i++)
            x[i] = i >= N && at_hi[i] * s[i - N] < 0.0 ? 0.0 : at_lo[i];
        t = t + lo;
        h = h - lo;
    }
    /* MAX_CROSSINGS reversals in one step: the rest keeps the directions of its start */
    if ((rc = stage_inputs(p, tau, t, h, u)) || (rc = directions(p, x, u[0], s)) ||
        (rc = rk4(p, x, u, h, s, end)))
        return rc;
    for (int i = 0; i < 2 * N; i++)
        x[i] = end[i];
    return ARM_PLANT_OK;
}

/* Advance ``state`` by dt under its tau with ``substeps`` RK4 steps (Plant.step). */
static int step(const ArmPlantParams *p, double *state, double dt, int substeps)
{
    if (substeps < 1)
        return ARM_PLANT_BAD_ARGS;
    const double *tau = state + STATE_TAU;
    double h = dt / substeps;
    double t = state[STATE_T];
    double x[2 * N], u[3][N], end[2 * N];
    int rc;
    for (int i = 0; i < 2 * N; i++)
        x[i] = state[i];
    for (int s = 0; s < substeps; s++) {
        if (p->friction_on) {
            if ((rc = coulomb_step(p, tau, x, t, h)))
                return rc;
        } else {
            if ((rc = stage_inputs(p, tau, t, h, u)) || (rc = rk4(p, x, u, h, NULL, end)))
                return rc;
            for (int i = 0; i < 2 * N; i++)
                x[i] = end[i];
        }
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
