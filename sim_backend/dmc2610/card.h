/*
 * The emulated DMC2610's state, shared by the three parts of the library (docs/dmc2610.md):
 *
 *   emu.c   the vendor API (d2610_*), what the driver calls: the card's registers
 *   card.c  the card's hardware behind them: pulse generators, drives, brakes, watchdog relay,
 *           the plant step, and the emulator's own emu_* exports
 *   link.c  where the state lives (a shared mapping, so the card can sit in another process),
 *           its lock, and the lockstep handshake between the controller and the emulator
 *
 * The whole card is one struct in a file mapped MAP_SHARED (/dev/shm by default): the
 * emulator process (`railc-hil sim-plant dmc2610`) creates it and steps the drives and the
 * arm; the controller's copy of the library maps it at d2610_board_init, as the vendor's DLL
 * maps the PCI card's registers. Only fixed-size data: both processes see the same bytes.
 */
#ifndef DMC2610_CARD_H
#define DMC2610_CARD_H

#include <pthread.h>
#include <stdint.h>

#define AXES_PER_CARD 6
#define IO_BITS 32        /* general-purpose outputs and inputs, numbered 1..IO_BITS as in the vendor's examples */
#define ALM_BIT 0x0800    /* d2610_axis_io_status: servo alarm input */
#define SERVO_ON_LEVEL 0  /* SEVON level that enables the emulated drive */
#define MAX_ARGS 5
#define MAX_FAULTS 8
#define CARD_MAGIC 0x32434d44u /* "DMC2" */
#define CARD_VERSION 2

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
    /* holding brake: applied while the drive is off (spring-applied, released by servo-on) */
    double brake_torque; /* N·m or N it holds at most; 0: no brake */
    int braking;
    double brake_lock; /* where the brake grips, joint units */
};

enum fn {
    FN_BOARD_INIT, FN_BOARD_CLOSE, FN_WRITE_SEVON, FN_READ_SEVON, FN_DECEL_STOP, FN_IMD_STOP, FN_EMG_STOP,
    FN_GET_POSITION, FN_CHECK_DONE, FN_AXIS_IO_STATUS, FN_VARIETY, FN_READ_SPEED, FN_CHANGE_SPEED,
    FN_SET_PROFILE, FN_T_VMOVE, FN_GET_ENCODER, FN_SET_ENCODER, FN_WRITE_OUTBIT, FN_READ_INBIT,
    FN_COUNT
};

enum fault_kind { FAULT_ALARM = 1, FAULT_GLITCH = 2 };

struct scheduled_fault {
    int kind, pass, axis, counts, done;
    double time; /* s of pass time */
};

struct card {
    uint32_t magic, version, size;
    pthread_mutex_t lock; /* robust and process-shared: a killed process does not leave it held */
    pthread_cond_t edge;  /* controller -> emulator: a watchdog edge is waiting to be stepped (lockstep) */
    pthread_cond_t done;  /* emulator -> controller: the edges so far are stepped */
    int ready;            /* the emulator has attached the arm and serves the card */
    int lockstep;         /* 1: one sample per watchdog edge; 0: the emulator follows the wall clock */
    double sample_time;   /* lockstep: card time per watchdog edge (the controller's sample time) */
    long edges_requested, edges_stepped;
    double wall_base; /* free running: CLOCK_MONOTONIC at card time 0 */

    int cards_present; /* what d2610_board_init will find */
    int open;
    struct axis ax[AXES_PER_CARD];
    int n_joints;
    double q[AXES_PER_CARD], qdot[AXES_PER_CARD];
    double servo_period;
    double time; /* card time of the last drive period stepped, s */
    long steps;
    int plant_failed;

    /* general-purpose I/O and the watchdog relay on the servo-on line */
    uint32_t outputs;
    int watchdog_output; /* output bit that feeds the relay (1-based); 0: no relay fitted */
    int relay_input;     /* input bit wired to the relay's monitor contact (1-based); 0: none */
    double relay_time;   /* s without an edge after which the relay drops out */
    int relay_closed;
    double last_edge;       /* card time of the last edge on watchdog_output */
    double relay_opened_at; /* card time the relay last dropped out */
    double longest_gap;     /* the longest time between two edges since d2610_board_init, s: the relay time's margin */
    int fed;                /* an edge has come since d2610_board_init */
    long relay_trips;       /* drop-outs that cut a servo-on the controller had commanded */

    /* the emulator's side channel (sim_backend/dmc2610/control.py): pass index and faults */
    int pass_index; /* the pass running, as the side channel says; -1 between passes */
    double pass_t0; /* card time pass_index began */
    struct scheduled_fault faults[MAX_FAULTS];
    int n_faults;

    /* free running: how far behind the wall clock the stepped state was at encoder reads */
    long lag_reads, late_reads;
    double lag_sum, lag_max;
    double wake_max; /* free running: the emulator's latest wake-up after a drive period's end, s */

    long calls[FN_COUNT];
    double last_args[FN_COUNT][MAX_ARGS];
    int errors;
    char last_error[200];
};

extern struct card *card; /* the mapped card, NULL while this process has none */
extern const char *const fn_names[FN_COUNT];

/* link.c */
int link_enter(void);             /* lock, then (lockstep) wait until every edge so far is stepped; 0: no card */
void link_leave(void);            /* unlock */
void link_edge(void);             /* a watchdog edge: step it here (emulator in this process) or hand it over */
double link_now(void);            /* card time now: stepped time (lockstep) or wall clock (free running) */
int link_map_client(void);        /* d2610_board_init: map the card the emulator serves; 0: none */
void link_unmap_client(void);     /* d2610_board_close */
int link_lock(void);              /* the bare lock (0 ok) */
void link_unlock(void);

/* card.c */
void card_step(double h);         /* one drive period: relay, pulse generators, drives, brakes, plant */
void card_advance(double seconds); /* whole drive periods, the last shortened to land on `seconds` */
void card_watchdog_edge(double t); /* the relay sees an edge at card time t */
void card_stop_axis(struct axis *a);
void card_misuse(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
int64_t card_encoder_counts(const struct axis *a, double lag);

#endif
