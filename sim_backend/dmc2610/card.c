/*
 * The emulated DMC2610's hardware: what happens on the card and behind it between the driver's
 * calls (docs/dmc2610.md).
 *
 * Per drive period: the watchdog relay (a retriggerable timer on the servo-on line: it drops out
 * relay_time after the last edge on its feed output), the pulse generators (T-profile ramps,
 * stops), and behind each pulse output a position-mode drive, the DCS303 stand-in: PD on (whole
 * pulses received - encoder position) with the pulse rate as velocity reference, on while its
 * SEVON input is at level 0, the relay is closed and no alarm is raised; a disabled drive follows
 * the shaft so enabling does not jerk, and a joint with a holding brake is gripped by it while its
 * drive is off (spring-applied, released by servo-on; it slips above brake_torque). The drives'
 * torques go to the plant callback, which integrates the arm and returns its state; the encoder
 * registers follow it.
 *
 * The emu_* exports are the emulator's own: never called by the driver.
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "card.h"

#define API __attribute__((visibility("default")))

/* dt, torques in; positions and velocities out; the pass the controller says runs and the time
 * into it. Returns non-zero if the integration failed (the arm is then left where it was). */
typedef int (*emu_plant_fn)(double dt, const double *tau, double *q, double *qdot, int pass_index, double pass_time);

static emu_plant_fn plant; /* in the emulator's process only */

const char *const fn_names[FN_COUNT] = {
    "d2610_board_init", "d2610_board_close", "d2610_write_SEVON_PIN", "d2610_read_SEVON_PIN",
    "d2610_decel_stop", "d2610_imd_stop", "d2610_emg_stop", "d2610_get_position", "d2610_check_done",
    "d2610_axis_io_status", "d2610_variety_speed_range", "d2610_read_current_speed", "d2610_change_speed",
    "d2610_set_profile", "d2610_t_vmove", "d2610_get_encoder", "d2610_set_encoder", "d2610_write_outbit",
    "d2610_read_inbit",
};

void card_misuse(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(card->last_error, sizeof card->last_error, fmt, ap);
    va_end(ap);
    card->errors++;
}

int64_t card_encoder_counts(const struct axis *a, double lag) {
    double pos = 0.0;
    if (a->joint >= 0) pos = floor((card->q[a->joint] + card->qdot[a->joint] * lag) * a->counts_per_unit);
    if (!(fabs(pos) < 0x1p62)) pos = pos > 0 ? 0x1p62 : -0x1p62; /* a runaway arm, not undefined behaviour */
    return (int64_t)pos + a->enc_offset;
}

void card_stop_axis(struct axis *a) {
    a->motion = STOPPED;
    a->speed = a->target = 0.0;
}

static double ramp_rate(const struct axis *a) {
    /* the profile's acceleration; a profile without a ramp changes speed at once */
    double span = a->max_vel - a->min_vel;
    return (a->tacc > 0 && span > 0) ? span / a->tacc : INFINITY;
}

void card_watchdog_edge(double t) {
    if (card->fed && t - card->last_edge > card->longest_gap) card->longest_gap = t - card->last_edge;
    card->fed = 1;
    card->last_edge = t;
    card->relay_closed = 1; /* a retriggerable relay pulls in at the first edge */
}

static void relay_check(void) {
    if (card->watchdog_output && card->relay_closed && card->time - card->last_edge >= card->relay_time) {
        card->relay_closed = 0;
        card->relay_opened_at = card->time;
        for (int i = 0; i < AXES_PER_CARD; i++) {
            if (card->ax[i].joint >= 0 && card->ax[i].sevon_level == SERVO_ON_LEVEL) { /* it cut a servo-on */
                card->relay_trips++;
                break;
            }
        }
    }
}

static void pulse_generator(struct axis *a, double h) {
    if (a->motion == RUNNING && a->speed != a->target) {
        double dv = ramp_rate(a) * h;
        a->speed = a->speed < a->target ? fmin(a->target, a->speed + dv) : fmax(a->target, a->speed - dv);
    } else if (a->motion == DECELERATING) {
        a->speed = fmax(0.0, a->speed - a->decel * h);
        if (a->speed == 0.0) card_stop_axis(a);
    }
    a->pulses += a->dir * a->speed * h;
}

/* The brake's grip: stiff towards where it closed, slipping above its holding torque. */
static double brake(struct axis *a, int j) {
    double q = card->q[j], v = card->qdot[j];
    if (!a->braking) {
        a->braking = 1;
        a->brake_lock = q;
    }
    double damp = -a->kd * v, t = a->kp * (a->brake_lock - q) + damp;
    if (fabs(t) > a->brake_torque) {
        t = copysign(a->brake_torque, t);
        a->brake_lock = q + (t - damp) / a->kp;
    }
    return t;
}

static void fire_faults(void) {
    for (int i = 0; i < card->n_faults; i++) {
        struct scheduled_fault *f = &card->faults[i];
        if (f->done || f->pass != card->pass_index || card->time - card->pass_t0 < f->time - 1e-12) continue;
        if (f->kind == FAULT_ALARM) card->ax[f->axis].alarm = 1;
        else card->ax[f->axis].enc_offset += f->counts;
        f->done = 1;
    }
}

void card_step(double h) {
    double tau[AXES_PER_CARD] = {0};
    relay_check();
    int relay_ok = !card->watchdog_output || card->relay_closed;
    for (int i = 0; i < AXES_PER_CARD; i++) {
        struct axis *a = &card->ax[i];
        double before = floor(a->pulses);
        pulse_generator(a, h);
        int j = a->joint;
        if (j < 0) continue;
        double q_enc = floor(card->q[j] * a->counts_per_unit) / a->counts_per_unit;
        int on = a->sevon_level == SERVO_ON_LEVEL && relay_ok && !a->alarm;
        if (on && a->drive_on) {
            a->braking = 0;
            a->ref += (floor(a->pulses) - before) / a->pulses_per_unit;
            double v_ref = a->dir * a->speed / a->pulses_per_unit;
            tau[j] = a->kp * (a->ref - q_enc) + a->kd * (v_ref - card->qdot[j]);
        } else {
            a->ref = q_enc; /* a disabled drive follows the shaft, so enabling does not jerk */
            if (a->brake_torque > 0) tau[j] = brake(a, j);
        }
        a->drive_on = on;
    }
    if (plant && !card->plant_failed) {
        double pass_time = card->pass_index >= 0 ? card->time - card->pass_t0 : 0.0;
        if (plant(h, tau, card->q, card->qdot, card->pass_index, pass_time) != 0) {
            card->plant_failed = 1; /* a real drive trips on overcurrent: every alarm raised */
            for (int i = 0; i < AXES_PER_CARD; i++)
                if (card->ax[i].joint >= 0) card->ax[i].alarm = 1;
        }
    }
    card->time += h;
    card->steps++;
    if (card->n_faults) fire_faults();
}

/* ---- the emulator's own exports ------------------------------------------------------------ */

/* Connect n joints of a plant to card axes: per joint the card axis, the encoder counts and
 * command pulses per joint unit (rad or m), the drive's PD gains (N·m/rad and N·m·s/rad, or N/m
 * and N·s/m) and its holding brake (N·m or N; 0: none). The plant is called with dt = 0 once to
 * read its state. Returns 0, or -1 (and a message in emu_last_error). */
API int emu_attach_plant(emu_plant_fn fn, int n, const int *axes, const double *counts_per_unit,
                         const double *pulses_per_unit, const double *kp, const double *kd,
                         const double *brake_torque) {
    if (!card || !fn || n < 1 || n > AXES_PER_CARD) {
        if (card) card_misuse("emu_attach_plant: need a plant and 1..%d joints, got %d", AXES_PER_CARD, n);
        return -1;
    }
    for (int j = 0; j < n; j++) {
        if (axes[j] < 0 || axes[j] >= AXES_PER_CARD || card->ax[axes[j]].joint >= 0) {
            card_misuse("emu_attach_plant: joint %d: axis %d is out of range or taken", j, axes[j]);
            return -1;
        }
        if (!(counts_per_unit[j] > 0 && pulses_per_unit[j] > 0 && kp[j] > 0 && kd[j] >= 0 && brake_torque[j] >= 0)) {
            card_misuse("emu_attach_plant: joint %d: scales and kp must be > 0, the rest >= 0", j);
            return -1;
        }
        struct axis *a = &card->ax[axes[j]];
        a->joint = j;
        a->counts_per_unit = counts_per_unit[j];
        a->pulses_per_unit = pulses_per_unit[j];
        a->kp = kp[j];
        a->kd = kd[j];
        a->brake_torque = brake_torque[j];
    }
    double zero[AXES_PER_CARD] = {0};
    plant = fn;
    card->n_joints = n;
    plant(0.0, zero, card->q, card->qdot, -1, 0.0);
    return 0;
}

/* The watchdog relay: fed by general-purpose output `output` (1-based; 0: no relay, servo-on
 * wired straight), its monitor contact on input `input` (0: not wired), dropping out after
 * relay_time s without an edge. */
API int emu_set_watchdog(int output, int input, double relay_time) {
    if (!card) return -1;
    if (output < 0 || output > IO_BITS || input < 0 || input > IO_BITS || (output && !(relay_time > 0))) return -1;
    if (card->lockstep && output && relay_time <= card->sample_time) return -1; /* it would drop every tick */
    card->watchdog_output = output;
    card->relay_input = input;
    card->relay_time = relay_time;
    card->relay_closed = 0;
    return 0;
}

void card_advance(double seconds) {
    int n = (int)ceil(seconds / card->servo_period - 1e-9);
    if (n < 1) n = 1;
    double h = seconds / n;
    for (int k = 0; k < n; k++) card_step(h);
}

/* The emulator in this process: card, drives and plant forward by `seconds` (in-process tests). */
API int emu_advance(double seconds) {
    if (!card || !plant) return -1;
    if (!(seconds > 0)) return 0;
    link_lock();
    card_advance(seconds);
    link_unlock();
    return 0;
}

/* The side channel: pass `index` begins now (pass time restarts, that pass's disturbance and
 * faults are armed). */
API void emu_start_pass(int index) {
    if (!card) return;
    link_lock();
    card->pass_index = index;
    card->pass_t0 = link_now();
    link_unlock();
}

/* The pass has ended: no pass runs until the next start (the disturbance is off in the reset
 * moves), and its faults that have not fired never will. */
API void emu_end_pass(void) {
    if (!card) return;
    link_lock();
    for (int i = 0; i < card->n_faults; i++)
        if (card->faults[i].pass == card->pass_index) card->faults[i].done = 1;
    card->pass_index = -1;
    link_unlock();
}

/* A fault `time` s into pass `pass`: kind 1 the drive alarm of card axis `axis`, kind 2 an
 * encoder glitch of `counts`. Returns 0, or -1 when full or out of range. */
API int emu_schedule_fault(int kind, int pass, double time, int axis, int counts) {
    if (!card || (kind != FAULT_ALARM && kind != FAULT_GLITCH) || axis < 0 || axis >= AXES_PER_CARD || pass < 0 ||
        !(time >= 0))
        return -1;
    link_lock();
    int ok = card->n_faults < MAX_FAULTS;
    if (ok) card->faults[card->n_faults++] = (struct scheduled_fault){kind, pass, axis, counts, 0, time};
    link_unlock();
    return ok ? 0 : -1;
}

/* How many cards d2610_board_init will find (0: the missing-card fault). */
API void emu_set_cards(int n) {
    if (card) card->cards_present = n > 0 ? 1 : 0;
}

API void emu_set_alarm(int axis, int on) {
    if (card && axis >= 0 && axis < AXES_PER_CARD) card->ax[axis].alarm = on != 0;
}

/* An encoder glitch: the register jumps by `counts` (noise on the A/B lines). */
API void emu_glitch(int axis, int counts) {
    if (card && axis >= 0 && axis < AXES_PER_CARD) card->ax[axis].enc_offset += counts;
}

/* ---- inspection ------------------------------------------------------------------------------ */

API int emu_lockstep(void) { return card ? card->lockstep : -1; }

API double emu_time(void) { return card ? card->time : NAN; }

API long emu_steps(void) { return card ? card->steps : -1; }

API int emu_plant_failed(void) { return card ? card->plant_failed : -1; }

/* The SEVON output level of an axis, also while the card is closed (it keeps its last level). */
API int emu_sevon(int axis) { return card && axis >= 0 && axis < AXES_PER_CARD ? card->ax[axis].sevon_level : -1; }

/* Whether the drive behind a card axis is powered (SEVON, relay and alarm all allowing it). */
API int emu_drive_on(int axis) { return card && axis >= 0 && axis < AXES_PER_CARD ? card->ax[axis].drive_on : -1; }

/* Signed pulse rate of an axis now (pulses/s; negative in the negative direction). */
API double emu_pulse_rate(int axis) {
    if (!card || axis < 0 || axis >= AXES_PER_CARD) return 0.0;
    return card->ax[axis].dir * card->ax[axis].speed;
}

/* The arm's state: joint j's position and velocity (SI units), as last stepped. */
API int emu_joint(int j, double *q, double *qdot) {
    if (!card || j < 0 || j >= card->n_joints) return -1;
    link_lock();
    *q = card->q[j];
    *qdot = card->qdot[j];
    link_unlock();
    return 0;
}

/* The relay: closed now, card time of the last feed edge and of the last drop-out, drop-outs that
 * cut servo-on (not those after the controller switched the servos off), and the longest time
 * between two edges since d2610_board_init. */
API int emu_relay(double *last_edge, double *opened_at, long *trips, double *longest_gap) {
    if (!card) return -1;
    link_lock();
    int closed = card->relay_closed;
    *last_edge = card->last_edge;
    *opened_at = card->relay_opened_at;
    *trips = card->relay_trips;
    *longest_gap = card->longest_gap;
    link_unlock();
    return closed;
}

/* Free running: encoder reads, those that found the stepped state more than two drive periods
 * behind the wall clock, the mean and largest lag (s), and the emulator's latest wake-up (s
 * after the end of the drive period it was to step). */
API void emu_lag(long *reads, long *late, double *mean, double *max, double *wake_max) {
    if (!card) return;
    link_lock();
    *reads = card->lag_reads;
    *late = card->late_reads;
    *mean = card->lag_reads ? card->lag_sum / card->lag_reads : 0.0;
    *max = card->lag_max;
    *wake_max = card->wake_max;
    link_unlock();
}

/* Calls of a vendor function so far, or -1 for a name this library does not export. */
API long emu_calls(const char *name) {
    if (!card) return -1;
    for (int f = 0; f < FN_COUNT; f++)
        if (strcmp(name, fn_names[f]) == 0) return card->calls[f];
    return -1;
}

/* The arguments of the last call of a vendor function, as doubles, into out[0..n-1]. */
API int emu_last_args(const char *name, double *out, int n) {
    if (!card) return -1;
    for (int f = 0; f < FN_COUNT; f++) {
        if (strcmp(name, fn_names[f]) == 0) {
            for (int i = 0; i < n && i < MAX_ARGS; i++) out[i] = card->last_args[f][i];
            return 0;
        }
    }
    return -1;
}

API int emu_errors(void) { return card ? card->errors : -1; }

API const char *emu_last_error(void) { return card ? card->last_error : "no card mapped"; }
