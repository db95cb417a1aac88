/*
 * An emulated Leadshine DMC2610 motion card with the vendor library's ABI (DMC2610.dll).
 *
 * The d2610_* functions below have the vendor header's names and signatures, so the driver
 * (drivers/dmc2610/) loads this library exactly as it loads the real one. The DLL is 32-bit
 * Windows code, where `long` is 32 bits; here it is int32_t, so the encoder register keeps the
 * card's 32-bit wrap-around on a 64-bit Linux too.
 *
 * These functions are the card's registers: they read and change the card's state (card.h),
 * which the emulator process maps too and steps (card.c: pulse generators, drives, arm). Where
 * that state lives and how a call waits for the emulator in lockstep: link.c.
 *
 * What is emulated: one card (6 axes) with a T-profile pulse generator per axis (d2610_set_profile,
 * d2610_t_vmove, d2610_change_speed after d2610_variety_speed_range, the three stops), the command
 * pulse counters, the 32-bit encoder registers, the SEVON outputs, the ALM inputs (bit 11 of
 * d2610_axis_io_status) and 32 general-purpose outputs and inputs, one output of which may feed
 * the watchdog relay on the servo-on line (one input reading its contact).
 *
 * Free running, a read between two of the emulator's drive periods sees the counters where the
 * last period left them, carried forward to the wall clock at their rates (encoder at the arm's
 * velocity, pulse counter at its pulse rate): the card's counters run continuously, the arm is
 * integrated in 1 ms steps. They are carried two periods at most: a card whose emulator has
 * fallen further behind (or stopped) stands still until it catches up.
 *
 * Where the vendor manual leaves behaviour open, this emulator is strict: a call it does not
 * accept (a speed change without d2610_variety_speed_range, a t_vmove on a moving axis, a call
 * before d2610_board_init...) is ignored and counted, so a test can require a driver to make none.
 *
 * Build: make -C sim_backend/dmc2610 (gcc -shared; see the Makefile).
 */
#define _GNU_SOURCE
#include <math.h>
#include <stdint.h>
#include <stdio.h>

#include "card.h"

#ifdef _WIN32
#define API __declspec(dllexport)
#define CALL __stdcall
#else
#define API __attribute__((visibility("default")))
#define CALL
#endif

typedef uint16_t WORD;
typedef int32_t LONG32; /* the vendor header's long */

#define CARRY_PERIODS 2 /* drive periods the counters are carried forward at most; an emulator further behind is late */

static void note(enum fn f, int n, const double *args) {
    card->calls[f]++;
    for (int i = 0; i < n && i < MAX_ARGS; i++) card->last_args[f][i] = args[i];
}

/* Enter a vendor call: the card locked and up to date, the call counted; 0 when there is no card. */
static int enter(enum fn f, int n, const double *args) {
    if (!link_enter()) return 0;
    note(f, n, args);
    return 1;
}

/* The axis record for a call, or NULL (counted as misuse) when the card is closed or the axis
 * does not exist. */
static struct axis *axis_for(enum fn f, WORD axis) {
    if (!card->open) {
        card_misuse("%s(%u) before d2610_board_init", fn_names[f], axis);
        return NULL;
    }
    if (axis >= AXES_PER_CARD) {
        card_misuse("%s: axis %u does not exist (%d axes)", fn_names[f], axis, AXES_PER_CARD);
        return NULL;
    }
    return &card->ax[axis];
}

/* A general-purpose I/O bit of card 0, or 0 (counted as misuse) for anything else. */
static int bit_for(enum fn f, WORD cardno, WORD bitno) {
    if (!card->open) {
        card_misuse("%s before d2610_board_init", fn_names[f]);
        return 0;
    }
    if (cardno >= card->cards_present || bitno < 1 || bitno > IO_BITS) {
        card_misuse("%s: card %u bit %u does not exist (%d card, bits 1..%d)", fn_names[f], cardno, bitno,
                    card->cards_present, IO_BITS);
        return 0;
    }
    return bitno;
}

/* How far the counters are carried forward from the last stepped drive period: free running, the
 * wall clock's lead, at most CARRY_PERIODS periods (an emulator further behind has fallen late, and
 * its counters stop there until it catches up: the card's clock stands, which the driver sees as a
 * stale sample); 0 in lockstep. */
static double lag(int count) {
    if (card->lockstep) return 0.0;
    double d = link_now() - card->time, cap = CARRY_PERIODS * card->servo_period;
    if (d < 0) d = 0;
    if (count) {
        card->lag_reads++;
        card->lag_sum += d;
        if (d > card->lag_max) card->lag_max = d;
        if (d > cap) card->late_reads++;
    }
    return d < cap ? d : cap;
}

/* ---- the vendor API ---------------------------------------------------------------------- */

API WORD CALL d2610_board_init(void) {
    if (!link_map_client()) return 0;
    if (!enter(FN_BOARD_INIT, 0, NULL)) return 0;
    WORD cards = 0;
    if (!card->ready) {
        fprintf(stderr, "dmc2610 emulator: the card's emulator has not attached the arm yet\n");
    } else if (card->cards_present) {
        for (int i = 0; i < AXES_PER_CARD; i++) card_stop_axis(&card->ax[i]); /* initialisation stops the pulses */
        card->fed = 0;
        card->open = 1;
        cards = (WORD)card->cards_present;
    }
    link_leave();
    if (!cards) link_unmap_client();
    return cards;
}

API void CALL d2610_board_close(void) {
    if (!enter(FN_BOARD_CLOSE, 0, NULL)) return;
    card->open = 0;
    link_leave();
    link_unmap_client();
}

API void CALL d2610_write_SEVON_PIN(WORD axis, WORD on_off) {
    if (!enter(FN_WRITE_SEVON, 2, (double[]){axis, on_off})) return;
    struct axis *a = axis_for(FN_WRITE_SEVON, axis);
    if (a) a->sevon_level = on_off ? 1 : 0;
    link_leave();
}

API int CALL d2610_read_SEVON_PIN(WORD axis) {
    if (!enter(FN_READ_SEVON, 1, (double[]){axis})) return 0;
    struct axis *a = axis_for(FN_READ_SEVON, axis);
    int level = a ? a->sevon_level : 0;
    link_leave();
    return level;
}

API void CALL d2610_decel_stop(WORD axis, double Tdec) {
    if (!enter(FN_DECEL_STOP, 2, (double[]){axis, Tdec})) return;
    struct axis *a = axis_for(FN_DECEL_STOP, axis);
    if (a && a->motion != STOPPED) {
        if (Tdec > 0) {
            a->motion = DECELERATING;
            a->decel = a->speed / Tdec;
        } else {
            card_stop_axis(a);
        }
    }
    link_leave();
}

API void CALL d2610_imd_stop(WORD axis) {
    if (!enter(FN_IMD_STOP, 1, (double[]){axis})) return;
    struct axis *a = axis_for(FN_IMD_STOP, axis);
    if (a) card_stop_axis(a);
    link_leave();
}

API void CALL d2610_emg_stop(void) {
    if (!enter(FN_EMG_STOP, 0, NULL)) return;
    if (!card->open) card_misuse("d2610_emg_stop before d2610_board_init");
    else
        for (int i = 0; i < AXES_PER_CARD; i++) card_stop_axis(&card->ax[i]);
    link_leave();
}

API LONG32 CALL d2610_get_position(WORD axis) {
    if (!enter(FN_GET_POSITION, 1, (double[]){axis})) return 0;
    struct axis *a = axis_for(FN_GET_POSITION, axis);
    LONG32 value = a ? (LONG32)(uint32_t)(int64_t)floor(a->pulses + a->dir * a->speed * lag(0)) : 0;
    link_leave();
    return value;
}

API WORD CALL d2610_check_done(WORD axis) {
    if (!enter(FN_CHECK_DONE, 1, (double[]){axis})) return 1;
    struct axis *a = axis_for(FN_CHECK_DONE, axis);
    WORD done = a ? (WORD)(a->motion == STOPPED) : 1;
    link_leave();
    return done;
}

API WORD CALL d2610_axis_io_status(WORD axis) {
    if (!enter(FN_AXIS_IO_STATUS, 1, (double[]){axis})) return 0;
    struct axis *a = axis_for(FN_AXIS_IO_STATUS, axis);
    WORD status = (WORD)(a && a->alarm ? ALM_BIT : 0);
    link_leave();
    return status;
}

API void CALL d2610_variety_speed_range(WORD axis, WORD chg_enable, double Max_Vel) {
    if (!enter(FN_VARIETY, 3, (double[]){axis, chg_enable, Max_Vel})) return;
    struct axis *a = axis_for(FN_VARIETY, axis);
    if (a && chg_enable && !(Max_Vel > 0)) {
        card_misuse("d2610_variety_speed_range(%u): Max_Vel %g must be > 0", axis, Max_Vel);
    } else if (a) {
        a->variety_enabled = chg_enable != 0;
        a->variety_max = Max_Vel;
    }
    link_leave();
}

API double CALL d2610_read_current_speed(WORD axis) {
    if (!enter(FN_READ_SPEED, 1, (double[]){axis})) return 0.0;
    struct axis *a = axis_for(FN_READ_SPEED, axis);
    double speed = a ? a->speed : 0.0;
    link_leave();
    return speed;
}

API void CALL d2610_change_speed(WORD axis, double Curr_Vel) {
    if (!enter(FN_CHANGE_SPEED, 2, (double[]){axis, Curr_Vel})) return;
    struct axis *a = axis_for(FN_CHANGE_SPEED, axis);
    if (!a) {
    } else if (!a->variety_enabled) {
        card_misuse("d2610_change_speed(%u) without d2610_variety_speed_range", axis);
    } else if (a->motion != RUNNING) {
        card_misuse("d2610_change_speed(%u) on an axis that is not in a continuous move", axis);
    } else if (!(Curr_Vel >= 0)) {
        card_misuse("d2610_change_speed(%u): speed %g must be >= 0 (the direction is t_vmove's)", axis, Curr_Vel);
    } else {
        a->target = Curr_Vel < a->variety_max ? Curr_Vel : a->variety_max;
    }
    link_leave();
}

API void CALL d2610_set_profile(WORD axis, double Min_Vel, double Max_Vel, double Tacc, double Tdec) {
    if (!enter(FN_SET_PROFILE, 5, (double[]){axis, Min_Vel, Max_Vel, Tacc, Tdec})) return;
    struct axis *a = axis_for(FN_SET_PROFILE, axis);
    if (a && !(Min_Vel >= 0 && Max_Vel >= Min_Vel && Max_Vel > 0 && Tacc >= 0 && Tdec >= 0)) {
        card_misuse("d2610_set_profile(%u, %g, %g, %g, %g): need 0 <= Min_Vel <= Max_Vel, Max_Vel > 0, times >= 0",
                    axis, Min_Vel, Max_Vel, Tacc, Tdec);
    } else if (a) {
        a->min_vel = Min_Vel;
        a->max_vel = Max_Vel;
        a->tacc = Tacc;
        a->tdec = Tdec;
    }
    link_leave();
}

API void CALL d2610_t_vmove(WORD axis, WORD dir) {
    if (!enter(FN_T_VMOVE, 2, (double[]){axis, dir})) return;
    struct axis *a = axis_for(FN_T_VMOVE, axis);
    if (!a) {
    } else if (dir > 1) {
        card_misuse("d2610_t_vmove(%u): dir %u is neither 0 (negative) nor 1 (positive)", axis, dir);
    } else if (a->motion != STOPPED) {
        card_misuse("d2610_t_vmove(%u) on a moving axis", axis);
    } else if (!(a->max_vel > 0)) {
        card_misuse("d2610_t_vmove(%u) without a profile (d2610_set_profile)", axis);
    } else {
        a->motion = RUNNING;
        a->dir = dir ? 1 : -1;
        a->speed = a->min_vel;
        a->target = a->max_vel;
    }
    link_leave();
}

API LONG32 CALL d2610_get_encoder(WORD axis) {
    if (!enter(FN_GET_ENCODER, 1, (double[]){axis})) return 0;
    struct axis *a = axis_for(FN_GET_ENCODER, axis);
    LONG32 value = a ? (LONG32)(uint32_t)card_encoder_counts(a, lag(1)) : 0;
    link_leave();
    return value;
}

API void CALL d2610_set_encoder(WORD axis, LONG32 encoder_value) {
    if (!enter(FN_SET_ENCODER, 2, (double[]){axis, encoder_value})) return;
    struct axis *a = axis_for(FN_SET_ENCODER, axis);
    if (a) a->enc_offset += (int64_t)encoder_value - card_encoder_counts(a, 0.0);
    link_leave();
}

API void CALL d2610_write_outbit(WORD cardno, WORD bitno, WORD on_off) {
    if (!enter(FN_WRITE_OUTBIT, 3, (double[]){cardno, bitno, on_off})) return;
    int bit = bit_for(FN_WRITE_OUTBIT, cardno, bitno);
    if (bit) {
        uint32_t mask = 1u << (bit - 1), before = card->outputs;
        card->outputs = on_off ? before | mask : before & ~mask;
        if (bit == card->watchdog_output && card->outputs != before) link_edge();
    }
    link_leave();
}

API int CALL d2610_read_inbit(WORD cardno, WORD bitno) {
    if (!enter(FN_READ_INBIT, 2, (double[]){cardno, bitno})) return 0;
    int bit = bit_for(FN_READ_INBIT, cardno, bitno);
    int level = bit && bit == card->relay_input && card->relay_closed; /* 1: the relay's contact is closed */
    link_leave();
    return level;
}
