/*
 * An emulated Leadshine DMC2610 motion card with the vendor library's ABI (DMC2610.dll).
 *
 * The d2610_* functions below have the vendor header's names and signatures, so the driver
 * (drivers/dmc2610*.py) loads this library exactly as it loads the real one. The DLL is 32-bit
 * Windows code, where `long` is 32 bits; here it is int32_t, so the encoder register keeps the
 * card's 32-bit wrap-around on a 64-bit Linux too.
 *
 * What is emulated: one card (6 axes) with a T-profile pulse generator per axis (d2610_set_profile,
 * d2610_t_vmove, d2610_change_speed after d2610_variety_speed_range, the three stops), the command
 * pulse counter, the 32-bit encoder registers, the SEVON outputs and the ALM inputs (bit 11 of
 * d2610_axis_io_status). Behind the pulse outputs sit position-mode drives, a stand-in for the
 * DCS303 on step/direction: a stiff PD on (pulse position - encoder position) with the pulse
 * rate as velocity reference, enabled while SEVON is at level 0 (the vendor examples switch
 * servos on with 0) and no alarm is raised. The drives' torques go to a plant callback that the
 * Python side registers (sim_backend/dmc2610_emu.py), which integrates the arm and returns its
 * joint positions and velocities; the encoder registers follow those positions.
 *
 * The real card runs on its own clock and has no step function. The emu_* exports are for the
 * emulator's owner only (never called by the driver): emu_advance(seconds) moves card, drives
 * and plant forward in lockstep with a test's clock; the others inject faults (missing card,
 * alarm, encoder glitch) and expose what a test needs to check (signed pulse rate, calls, API
 * misuse).
 *
 * Where the vendor manual leaves behaviour open, this emulator is strict: a call it does not
 * accept (a speed change without d2610_variety_speed_range, a t_vmove on a moving axis, a call
 * before d2610_board_init...) is ignored and counted, so a test can require a driver to make none.
 *
 * Build: make -C sim_backend (gcc -shared; see the Makefile).
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#ifdef _WIN32
#define API __declspec(dllexport)
#define CALL __stdcall
#else
#define API __attribute__((visibility("default")))
#define CALL
#endif

typedef uint16_t WORD;
typedef int32_t LONG32; /* the vendor header's long */

#define AXES_PER_CARD 6
#define ALM_BIT 0x0800   /* d2610_axis_io_status: servo alarm input */
#define SERVO_ON_LEVEL 0 /* SEVON level that enables the emulated drive */

typedef void (*emu_plant_fn)(double dt, const double *tau, double *q, double *qdot);

enum motion { STOPPED, RUNNING, DECELERATING };

struct axis {
    /* pulse generator */
    int motion;
    int dir;       /* +1 or -1 while moving */
    double speed;  /* pulse rate now, pulses/s (magnitude) */
    double target; /* pulse rate the generator ramps to */
    double min_vel, max_vel, tacc, tdec;
    double decel; /* pulses/s^2 of a deceleration in progress */
    int variety_enabled;
    double variety_max;
    double pulses; /* accumulated pulse phase; whole pulses are floor(pulses) */
    /* encoder register = floor(q * counts_per_unit) + enc_offset, seen modulo 2^32 */
    int64_t enc_offset;
    int sevon_level;
    int alarm;
    /* drive and joint behind this axis (joint < 0: nothing connected) */
    int joint;
    double counts_per_unit, pulses_per_unit, kp, kd;
    double ref; /* the drive's position command, joint units */
    int drive_on;
};

enum fn {
    FN_BOARD_INIT, FN_BOARD_CLOSE, FN_WRITE_SEVON, FN_READ_SEVON, FN_DECEL_STOP, FN_IMD_STOP, FN_EMG_STOP,
    FN_GET_POSITION, FN_CHECK_DONE, FN_AXIS_IO_STATUS, FN_VARIETY, FN_READ_SPEED, FN_CHANGE_SPEED,
    FN_SET_PROFILE, FN_T_VMOVE, FN_GET_ENCODER, FN_SET_ENCODER, FN_COUNT
};

static const char *const fn_names[FN_COUNT] = {
    "d2610_board_init", "d2610_board_close", "d2610_write_SEVON_PIN", "d2610_read_SEVON_PIN",
    "d2610_decel_stop", "d2610_imd_stop", "d2610_emg_stop", "d2610_get_position", "d2610_check_done",
    "d2610_axis_io_status", "d2610_variety_speed_range", "d2610_read_current_speed", "d2610_change_speed",
    "d2610_set_profile", "d2610_t_vmove", "d2610_get_encoder", "d2610_set_encoder",
};

#define MAX_ARGS 5

static struct {
    int cards_present; /* what d2610_board_init will find */
    int open;
    struct axis ax[AXES_PER_CARD];
    emu_plant_fn plant;
    int n_joints;
    int joint_axis[AXES_PER_CARD];
    double q[AXES_PER_CARD], qdot[AXES_PER_CARD];
    double servo_period;
    double time;
    long calls[FN_COUNT];
    double last_args[FN_COUNT][MAX_ARGS];
    int errors;
    char last_error[200];
} card;

static void note(enum fn f, int n, const double *args) {
    card.calls[f]++;
    for (int i = 0; i < n && i < MAX_ARGS; i++) card.last_args[f][i] = args[i];
}

static void misuse(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(card.last_error, sizeof card.last_error, fmt, ap);
    va_end(ap);
    card.errors++;
}

/* The axis record for a call, or NULL (counted as misuse) when the card is closed or the axis
 * does not exist. */
static struct axis *axis_for(enum fn f, WORD axis) {
    if (!card.open) {
        misuse("%s(%u) before d2610_board_init", fn_names[f], axis);
        return NULL;
    }
    if (axis >= AXES_PER_CARD) {
        misuse("%s: axis %u does not exist (%d axes)", fn_names[f], axis, AXES_PER_CARD);
        return NULL;
    }
    return &card.ax[axis];
}

static int64_t encoder_counts(const struct axis *a) {
    double pos = a->joint >= 0 ? floor(card.q[a->joint] * a->counts_per_unit) : 0.0;
    if (!(fabs(pos) < 0x1p62)) pos = pos > 0 ? 0x1p62 : -0x1p62; /* a runaway arm, not undefined behaviour */
    return (int64_t)pos + a->enc_offset;
}

static void stop_now(struct axis *a) {
    a->motion = STOPPED;
    a->speed = a->target = 0.0;
}

static double ramp_rate(const struct axis *a) {
    /* the profile's acceleration; a profile without a ramp changes speed at once */
    double span = a->max_vel - a->min_vel;
    return (a->tacc > 0 && span > 0) ? span / a->tacc : INFINITY;
}

static void reset_axis(struct axis *a) {
    memset(a, 0, sizeof *a);
    a->joint = -1;
    a->sevon_level = !SERVO_ON_LEVEL;
}

/* ---- the vendor API ---------------------------------------------------------------------- */

API WORD CALL d2610_board_init(void) {
    note(FN_BOARD_INIT, 0, NULL);
    if (card.cards_present && !card.plant) {
        fprintf(stderr, "dmc2610 emulator: no plant attached, so no card to find; the sim side attaches one "
                        "(python -m sim_backend.dmc2610_emu)\n");
        return 0;
    }
    card.open = card.cards_present > 0;
    return (WORD)card.cards_present;
}

API void CALL d2610_board_close(void) {
    note(FN_BOARD_CLOSE, 0, NULL);
    card.open = 0;
}

API void CALL d2610_write_SEVON_PIN(WORD axis, WORD on_off) {
    note(FN_WRITE_SEVON, 2, (double[]){axis, on_off});
    struct axis *a = axis_for(FN_WRITE_SEVON, axis);
    if (a) a->sevon_level = on_off ? 1 : 0;
}

API int CALL d2610_read_SEVON_PIN(WORD axis) {
    note(FN_READ_SEVON, 1, (double[]){axis});
    struct axis *a = axis_for(FN_READ_SEVON, axis);
    return a ? a->sevon_level : 0;
}

API void CALL d2610_decel_stop(WORD axis, double Tdec) {
    note(FN_DECEL_STOP, 2, (double[]){axis, Tdec});
    struct axis *a = axis_for(FN_DECEL_STOP, axis);
    if (!a || a->motion == STOPPED) return;
    if (!(Tdec > 0)) {
        stop_now(a);
        return;
    }
    a->motion = DECELERATING;
    a->decel = a->speed / Tdec;
}

API void CALL d2610_imd_stop(WORD axis) {
    note(FN_IMD_STOP, 1, (double[]){axis});
    struct axis *a = axis_for(FN_IMD_STOP, axis);
    if (a) stop_now(a);
}

API void CALL d2610_emg_stop(void) {
    note(FN_EMG_STOP, 0, NULL);
    if (!card.open) {
        misuse("d2610_emg_stop before d2610_board_init");
        return;
    }
    for (int i = 0; i < AXES_PER_CARD; i++) stop_now(&card.ax[i]);
}

API LONG32 CALL d2610_get_position(WORD axis) {
    note(FN_GET_POSITION, 1, (double[]){axis});
    struct axis *a = axis_for(FN_GET_POSITION, axis);
    return a ? (LONG32)(uint32_t)(int64_t)floor(a->pulses) : 0;
}

API WORD CALL d2610_check_done(WORD axis) {
    note(FN_CHECK_DONE, 1, (double[]){axis});
    struct axis *a = axis_for(FN_CHECK_DONE, axis);
    return a ? (WORD)(a->motion == STOPPED) : 1;
}

API WORD CALL d2610_axis_io_status(WORD axis) {
    note(FN_AXIS_IO_STATUS, 1, (double[]){axis});
    struct axis *a = axis_for(FN_AXIS_IO_STATUS, axis);
    return (WORD)(a && a->alarm ? ALM_BIT : 0);
}

API void CALL d2610_variety_speed_range(WORD axis, WORD chg_enable, double Max_Vel) {
    note(FN_VARIETY, 3, (double[]){axis, chg_enable, Max_Vel});
    struct axis *a = axis_for(FN_VARIETY, axis);
    if (!a) return;
    if (chg_enable && !(Max_Vel > 0)) {
        misuse("d2610_variety_speed_range(%u): Max_Vel %g must be > 0", axis, Max_Vel);
        return;
    }
    a->variety_enabled = chg_enable != 0;
    a->variety_max = Max_Vel;
}

API double CALL d2610_read_current_speed(WORD axis) {
    note(FN_READ_SPEED, 1, (double[]){axis});
    struct axis *a = axis_for(FN_READ_SPEED, axis);
    return a ? a->speed : 0.0;
}

API void CALL d2610_change_speed(WORD axis, double Curr_Vel) {
    note(FN_CHANGE_SPEED, 2, (double[]){axis, Curr_Vel});
    struct axis *a = axis_for(FN_CHANGE_SPEED, axis);
    if (!a) return;
    if (!a->variety_enabled) {
        misuse("d2610_change_speed(%u) without d2610_variety_speed_range", axis);
    } else if (a->motion != RUNNING) {
        misuse("d2610_change_speed(%u) on an axis that is not in a continuous move", axis);
    } else if (!(Curr_Vel >= 0)) {
        misuse("d2610_change_speed(%u): speed %g must be >= 0 (the direction is t_vmove's)", axis, Curr_Vel);
    } else {
        a->target = Curr_Vel < a->variety_max ? Curr_Vel : a->variety_max;
    }
}

API void CALL d2610_set_profile(WORD axis, double Min_Vel, double Max_Vel, double Tacc, double Tdec) {
    note(FN_SET_PROFILE, 5, (double[]){axis, Min_Vel, Max_Vel, Tacc, Tdec});
    struct axis *a = axis_for(FN_SET_PROFILE, axis);
    if (!a) return;
    if (!(Min_Vel >= 0 && Max_Vel >= Min_Vel && Max_Vel > 0 && Tacc >= 0 && Tdec >= 0)) {
        misuse("d2610_set_profile(%u, %g, %g, %g, %g): need 0 <= Min_Vel <= Max_Vel, Max_Vel > 0, times >= 0",
               axis, Min_Vel, Max_Vel, Tacc, Tdec);
        return;
    }
    a->min_vel = Min_Vel;
    a->max_vel = Max_Vel;
    a->tacc = Tacc;
    a->tdec = Tdec;
}

API void CALL d2610_t_vmove(WORD axis, WORD dir) {
    note(FN_T_VMOVE, 2, (double[]){axis, dir});
    struct axis *a = axis_for(FN_T_VMOVE, axis);
    if (!a) return;
    if (dir > 1) {
        misuse("d2610_t_vmove(%u): dir %u is neither 0 (negative) nor 1 (positive)", axis, dir);
    } else if (a->motion != STOPPED) {
        misuse("d2610_t_vmove(%u) on a moving axis", axis);
    } else if (!(a->max_vel > 0)) {
        misuse("d2610_t_vmove(%u) without a profile (d2610_set_profile)", axis);
    } else {
        a->motion = RUNNING;
        a->dir = dir ? 1 : -1;
        a->speed = a->min_vel;
        a->target = a->max_vel;
    }
}

API LONG32 CALL d2610_get_encoder(WORD axis) {
    note(FN_GET_ENCODER, 1, (double[]){axis});
    struct axis *a = axis_for(FN_GET_ENCODER, axis);
    return a ? (LONG32)(uint32_t)encoder_counts(a) : 0;
}

API void CALL d2610_set_encoder(WORD axis, LONG32 encoder_value) {
    note(FN_SET_ENCODER, 2, (double[]){axis, encoder_value});
    struct axis *a = axis_for(FN_SET_ENCODER, axis);
    if (a) a->enc_offset += (int64_t)encoder_value - encoder_counts(a);
}

/* ---- the emulator's own exports ---------------------------------------------------------- */

/* Back to power-up: one card present, nothing open or attached, counters and faults cleared. */
API void emu_reset(void) {
    memset(&card, 0, sizeof card);
    card.cards_present = 1;
    card.servo_period = 1e-3;
    for (int i = 0; i < AXES_PER_CARD; i++) reset_axis(&card.ax[i]);
}

/* Power-up state when the library is loaded, as the real card has after boot. */
__attribute__((constructor)) static void at_load(void) { emu_reset(); }

/* Connect n joints of a plant to card axes: per joint the card axis, the encoder counts and
 * command pulses per joint unit (rad or m) and the drive's PD gains (N·m/rad, N·m·s/rad or N/m,
 * N·s/m). The plant is called with dt = 0 once to read its state. Returns 0, or -1 (and a
 * message in emu_last_error) for bad arguments. */
API int emu_attach_plant(emu_plant_fn plant, int n, const int *axes, const double *counts_per_unit,
                         const double *pulses_per_unit, const double *kp, const double *kd) {
    if (!plant || n < 1 || n > AXES_PER_CARD) {
        misuse("emu_attach_plant: need a plant and 1..%d joints, got %d", AXES_PER_CARD, n);
        return -1;
    }
    for (int j = 0; j < n; j++) {
        if (axes[j] < 0 || axes[j] >= AXES_PER_CARD || card.ax[axes[j]].joint >= 0) {
            misuse("emu_attach_plant: joint %d: axis %d is out of range or taken", j, axes[j]);
            return -1;
        }
        if (!(counts_per_unit[j] > 0 && pulses_per_unit[j] > 0 && kp[j] >= 0 && kd[j] >= 0)) {
            misuse("emu_attach_plant: joint %d: scales must be > 0 and gains >= 0", j);
            return -1;
        }
        struct axis *a = &card.ax[axes[j]];
        a->joint = j;
        a->counts_per_unit = counts_per_unit[j];
        a->pulses_per_unit = pulses_per_unit[j];
        a->kp = kp[j];
        a->kd = kd[j];
        card.joint_axis[j] = axes[j];
    }
    double zero[AXES_PER_CARD] = {0};
    card.plant = plant;
    card.n_joints = n;
    plant(0.0, zero, card.q, card.qdot);
    return 0;
}

/* The drives' control period (s): emu_advance steps card, drives and plant at this rate. */
API int emu_set_servo_period(double seconds) {
    if (!(seconds > 0)) return -1;
    card.servo_period = seconds;
    return 0;
}

/* How many cards d2610_board_init will find (0: the missing-card fault). */
API void emu_set_cards(int n) { card.cards_present = n > 0 ? 1 : 0; }

API void emu_set_alarm(int axis, int on) {
    if (axis >= 0 && axis < AXES_PER_CARD) card.ax[axis].alarm = on != 0;
}

/* An encoder glitch: the register jumps by `counts` (noise on the A/B lines). */
API void emu_glitch(int axis, int counts) {
    if (axis >= 0 && axis < AXES_PER_CARD) card.ax[axis].enc_offset += counts;
}

/* One drive period: pulse generators, drives, plant. */
static void step(double h) {
    double tau[AXES_PER_CARD] = {0};
    for (int i = 0; i < AXES_PER_CARD; i++) {
        struct axis *a = &card.ax[i];
        double before = floor(a->pulses);
        if (a->motion == RUNNING && a->speed != a->target) {
            double dv = ramp_rate(a) * h;
            a->speed = a->speed < a->target ? fmin(a->target, a->speed + dv) : fmax(a->target, a->speed - dv);
        } else if (a->motion == DECELERATING) {
            a->speed = fmax(0.0, a->speed - a->decel * h);
            if (a->speed == 0.0) stop_now(a);
        }
        a->pulses += a->dir * a->speed * h;
        if (a->joint < 0) continue;
        double q_enc = floor(card.q[a->joint] * a->counts_per_unit) / a->counts_per_unit;
        int on = a->sevon_level == SERVO_ON_LEVEL && !a->alarm;
        if (on && a->drive_on) {
            a->ref += (floor(a->pulses) - before) / a->pulses_per_unit;
            double v_ref = a->dir * a->speed / a->pulses_per_unit;
            tau[a->joint] = a->kp * (a->ref - q_enc) + a->kd * (v_ref - card.qdot[a->joint]);
        } else {
            a->ref = q_enc; /* a disabled drive follows the shaft, so enabling does not jerk */
        }
        a->drive_on = on;
    }
    card.plant(h, tau, card.q, card.qdot);
    card.time += h;
}

/* Advance the card, its drives and the plant by `seconds` in whole drive periods (the last
 * period shortened to land on the time asked for). Returns 0, or -1 without a plant. */
API int emu_advance(double seconds) {
    if (!card.plant) {
        misuse("emu_advance without a plant (emu_attach_plant)");
        return -1;
    }
    if (!(seconds > 0)) return 0;
    int n = (int)ceil(seconds / card.servo_period - 1e-9);
    double h = seconds / n;
    for (int k = 0; k < n; k++) step(h);
    return 0;
}

API double emu_time(void) { return card.time; }

/* The SEVON output level of an axis, also while the card is closed (it keeps its last level). */
API int emu_sevon(int axis) { return axis >= 0 && axis < AXES_PER_CARD ? card.ax[axis].sevon_level : -1; }

/* Signed pulse rate of an axis now (pulses/s; negative in the negative direction). */
API double emu_pulse_rate(int axis) {
    if (axis < 0 || axis >= AXES_PER_CARD) return 0.0;
    return card.ax[axis].dir * card.ax[axis].speed;
}

/* Calls of a vendor function so far, or -1 for a name this library does not export. */
API long emu_calls(const char *name) {
    for (int f = 0; f < FN_COUNT; f++)
        if (strcmp(name, fn_names[f]) == 0) return card.calls[f];
    return -1;
}

/* The arguments of the last call of a vendor function, as doubles, into out[0..n-1]. */
API int emu_last_args(const char *name, double *out, int n) {
    for (int f = 0; f < FN_COUNT; f++) {
        if (strcmp(name, fn_names[f]) == 0) {
            for (int i = 0; i < n && i < MAX_ARGS; i++) out[i] = card.last_args[f][i];
            return 0;
        }
    }
    return -1;
}

API int emu_errors(void) { return card.errors; }

API const char *emu_last_error(void) { return card.last_error; }
