/*
 * Where the emulated card lives and how its two users meet (docs/dmc2610.md, "The emulated card").
 *
 * The card is a struct card in a file mapped MAP_SHARED. The emulator process creates it
 * (emu_host_create) and holds an exclusive flock on it for as long as it serves; the kernel drops
 * that lock when the process dies, however it dies, so d2610_board_init can tell a live card from a
 * file left behind (a shared flock that succeeds means nobody serves it: "no card"). The file is
 * $DMC2610_EMU_SHM, else /dev/shm/railc-hil-dmc2610.
 *
 * Every call of either side takes the card's mutex, which is process-shared and robust: a process
 * killed while holding it (SIGKILL in the middle of a d2610_* call) leaves it to the next taker,
 * who marks it consistent and goes on.
 *
 * Lockstep: the card's time advances one controller sample per edge on the watchdog output (the
 * driver toggles it once per tick, docs/dmc2610.md), as the CAN emulator advances one sample per
 * SYNC. With the emulator in this process (in-process tests) the edge is stepped at once in the
 * caller; across processes the edge is counted and signalled, and the controller's next call waits
 * until the emulator has stepped it, so every read sees the state after the edges before it.
 * Free running: the emulator steps the drive periods as the wall clock passes them
 * (emu_follow_wall) and the controller's calls never wait.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "card.h"

#define API __attribute__((visibility("default")))
#define DEFAULT_PATH "/dev/shm/railc-hil-dmc2610"
#define ENV_PATH "DMC2610_EMU_SHM"
#define STEP_WAIT 2.0   /* s a lockstep call waits for the emulator before it calls the card lost */
#define MAX_CATCH_UP 1.0 /* s of card time stepped at most in one go (free running); more is skipped */

struct card *card;
static int fd = -1;
static int host_local;  /* this process serves the card (and steps edges itself) */
static int client_open; /* d2610_board_init mapped it */
static int attached;    /* emu_attach mapped it (control, inspection) */
static int lost;        /* lockstep: the emulator stopped answering */
static char mapped_path[PATH_MAX];
static long skipped_periods; /* free running: drive periods skipped because the emulator fell too far behind */

static double monotonic(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static struct timespec at(double t) {
    struct timespec ts;
    ts.tv_sec = (time_t)floor(t);
    ts.tv_nsec = (long)((t - floor(t)) * 1e9);
    if (ts.tv_nsec >= 1000000000L) {
        ts.tv_sec++;
        ts.tv_nsec -= 1000000000L;
    }
    return ts;
}

int link_lock(void) {
    int rc = pthread_mutex_lock(&card->lock);
    if (rc == EOWNERDEAD) { /* its last holder died mid-call: the card's state is what it left */
        pthread_mutex_consistent(&card->lock);
        rc = 0;
    }
    return rc;
}

void link_unlock(void) { pthread_mutex_unlock(&card->lock); }

static int wait_on(pthread_cond_t *cond, double deadline) {
    struct timespec ts = at(deadline);
    int rc = pthread_cond_timedwait(cond, &card->lock, &ts);
    if (rc == EOWNERDEAD) {
        pthread_mutex_consistent(&card->lock);
        rc = 0;
    }
    return rc;
}

double link_now(void) { return card->lockstep ? card->time : monotonic() - card->wall_base; }

int link_enter(void) {
    if (!card || link_lock() != 0) return 0;
    if (card->lockstep && !host_local && !lost) {
        double deadline = monotonic() + STEP_WAIT;
        while (card->edges_stepped < card->edges_requested) {
            if (wait_on(&card->done, deadline) == ETIMEDOUT) {
                lost = 1;
                fprintf(stderr, "dmc2610 emulator: the card at %s stopped answering (%g s without a step): is "
                                "`railc-hil sim-plant dmc2610` still running?\n", mapped_path, STEP_WAIT);
                break;
            }
        }
    }
    return 1;
}

void link_leave(void) { link_unlock(); }

void link_edge(void) {
    card_watchdog_edge(link_now());
    if (!card->lockstep) return;
    if (host_local) {
        card_advance(card->sample_time);
        card->edges_requested++;
        card->edges_stepped++;
    } else {
        card->edges_requested++;
        pthread_cond_signal(&card->edge);
    }
}

static void unmap_if_unused(void) {
    if (host_local || client_open || attached || !card) return;
    munmap(card, sizeof *card);
    card = NULL;
    if (fd >= 0) close(fd);
    fd = -1;
    mapped_path[0] = '\0';
}

/* Map the card at path (no lock taken); 0 and a message on stderr when there is none. */
static int map_existing(const char *path, const char *who) {
    if (card) {
        if (strcmp(path, mapped_path) == 0) return 1;
        fprintf(stderr, "dmc2610 emulator: %s: this process already uses the card at %s, not %s\n", who,
                mapped_path, path);
        return 0;
    }
    int f = open(path, O_RDWR);
    if (f < 0) {
        fprintf(stderr, "dmc2610 emulator: %s: no card: %s: %s (start `railc-hil sim-plant dmc2610`, or set %s "
                        "to the path it serves)\n", who, path, strerror(errno), ENV_PATH);
        return 0;
    }
    struct stat st;
    if (flock(f, LOCK_SH | LOCK_NB) == 0) { /* nobody holds the emulator's exclusive lock */
        flock(f, LOCK_UN);
        close(f);
        fprintf(stderr, "dmc2610 emulator: %s: no card: nothing serves %s (left by an emulator that has "
                        "stopped)\n", who, path);
        return 0;
    }
    if (fstat(f, &st) != 0 || st.st_size != (off_t)sizeof *card) {
        close(f);
        fprintf(stderr, "dmc2610 emulator: %s: %s is not an emulated card of this build\n", who, path);
        return 0;
    }
    struct card *c = mmap(NULL, sizeof *c, PROT_READ | PROT_WRITE, MAP_SHARED, f, 0);
    if (c == MAP_FAILED) {
        close(f);
        fprintf(stderr, "dmc2610 emulator: %s: cannot map %s: %s\n", who, path, strerror(errno));
        return 0;
    }
    if (c->magic != CARD_MAGIC || c->version != CARD_VERSION || c->size != sizeof *c) {
        munmap(c, sizeof *c);
        close(f);
        fprintf(stderr, "dmc2610 emulator: %s: %s is not an emulated card of this build\n", who, path);
        return 0;
    }
    card = c;
    fd = f;
    snprintf(mapped_path, sizeof mapped_path, "%s", path);
    return 1;
}

static const char *configured_path(void) {
    const char *p = getenv(ENV_PATH);
    return p && *p ? p : DEFAULT_PATH;
}

int link_map_client(void) {
    if (!card && !map_existing(configured_path(), "d2610_board_init")) return 0;
    client_open = 1;
    lost = 0;
    return 1;
}

void link_unmap_client(void) {
    client_open = 0;
    unmap_if_unused();
}

/* ---- the emulator's side ------------------------------------------------------------------- */

/* Create and serve the card at path: lockstep (one sample_time per watchdog edge) or free
 * running, drives stepped every servo_period. Returns 0, or -1 with a message on stderr. */
API int emu_host_create(const char *path, int lockstep, double sample_time, double servo_period) {
    if (card) {
        fprintf(stderr, "dmc2610 emulator: this process already has a card (%s)\n", mapped_path);
        return -1;
    }
    if (!(servo_period > 0) || (lockstep && !(sample_time > 0))) {
        fprintf(stderr, "dmc2610 emulator: need servo_period > 0 and, in lockstep, sample_time > 0\n");
        return -1;
    }
    int f = open(path, O_RDWR | O_CREAT, 0600);
    if (f < 0) {
        fprintf(stderr, "dmc2610 emulator: cannot create %s: %s\n", path, strerror(errno));
        return -1;
    }
    if (flock(f, LOCK_EX | LOCK_NB) != 0) {
        close(f);
        fprintf(stderr, "dmc2610 emulator: %s is served by another emulator\n", path);
        return -1;
    }
    if (ftruncate(f, 0) != 0 || ftruncate(f, sizeof *card) != 0) {
        close(f);
        fprintf(stderr, "dmc2610 emulator: cannot size %s: %s\n", path, strerror(errno));
        return -1;
    }
    struct card *c = mmap(NULL, sizeof *c, PROT_READ | PROT_WRITE, MAP_SHARED, f, 0);
    if (c == MAP_FAILED) {
        close(f);
        fprintf(stderr, "dmc2610 emulator: cannot map %s: %s\n", path, strerror(errno));
        return -1;
    }
    memset(c, 0, sizeof *c);
    pthread_mutexattr_t ma;
    pthread_mutexattr_init(&ma);
    pthread_mutexattr_setpshared(&ma, PTHREAD_PROCESS_SHARED);
    pthread_mutexattr_setrobust(&ma, PTHREAD_MUTEX_ROBUST);
    pthread_mutex_init(&c->lock, &ma);
    pthread_mutexattr_destroy(&ma);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setpshared(&ca, PTHREAD_PROCESS_SHARED);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&c->edge, &ca);
    pthread_cond_init(&c->done, &ca);
    pthread_condattr_destroy(&ca);
    c->lockstep = lockstep != 0;
    c->sample_time = sample_time;
    c->servo_period = servo_period;
    c->cards_present = 1;
    c->pass_index = -1;
    for (int i = 0; i < AXES_PER_CARD; i++) {
        c->ax[i].joint = -1;
        c->ax[i].sevon_level = !SERVO_ON_LEVEL;
    }
    c->size = sizeof *c;
    c->version = CARD_VERSION;
    c->magic = CARD_MAGIC;
    card = c;
    fd = f;
    host_local = 1;
    skipped_periods = 0;
    snprintf(mapped_path, sizeof mapped_path, "%s", path);
    return 0;
}

/* The arm is attached: from now on d2610_board_init finds the card. Free running starts its
 * clock here. */
API void emu_host_ready(void) {
    link_lock();
    card->wall_base = monotonic() - card->time;
    card->ready = 1;
    link_unlock();
}

/* Stop serving: the file goes, controllers still mapping it find the card gone. */
API void emu_host_close(void) {
    if (!host_local) return;
    link_lock();
    card->ready = 0;
    pthread_cond_broadcast(&card->done);
    link_unlock();
    unlink(mapped_path);
    host_local = 0;
    client_open = 0;
    attached = 0;
    unmap_if_unused();
}

/* Lockstep: step the edges that are waiting, or wait up to timeout s for one. Returns the
 * number of samples stepped. */
API int emu_serve(double timeout) {
    if (!host_local || !card->lockstep) return -1;
    link_lock();
    double deadline = monotonic() + timeout;
    int n = 0;
    while (card->edges_stepped >= card->edges_requested) {
        if (wait_on(&card->edge, deadline) == ETIMEDOUT) {
            link_unlock();
            return 0;
        }
    }
    while (card->edges_stepped < card->edges_requested) {
        card_advance(card->sample_time);
        card->edges_stepped++;
        n++;
    }
    pthread_cond_broadcast(&card->done);
    link_unlock();
    return n;
}

/* Free running for `seconds` of wall time: each drive period is stepped once the wall clock has
 * passed its end (absolute deadlines, so the card keeps wall time however late one wake-up is).
 * Returns the periods stepped. */
API long emu_follow_wall(double seconds) {
    if (!host_local || card->lockstep) return -1;
    double end = monotonic() + seconds;
    long n = 0;
    while (monotonic() < end) {
        link_lock();
        double target = monotonic() - card->wall_base, period = card->servo_period;
        if (target - card->time > MAX_CATCH_UP) { /* stopped for a long while (debugger, SIGSTOP) */
            long skip = (long)((target - card->time - MAX_CATCH_UP) / period);
            skipped_periods += skip;
            card->wall_base += skip * period;
            target -= skip * period;
        }
        if (target - card->time - period > card->wake_max) card->wake_max = target - card->time - period;
        while (card->time + period <= target) {
            card_step(period);
            n++;
        }
        double next = card->wall_base + card->time + period;
        link_unlock();
        struct timespec ts = at(next);
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
    }
    return n;
}

API long emu_skipped_periods(void) { return skipped_periods; }

/* ---- control and inspection from any process ------------------------------------------------ */

/* Map the card at path for emu_* control and inspection (the emulator's side channel). */
API int emu_attach(const char *path) {
    if (!map_existing(path, "emu_attach")) return -1;
    attached = 1;
    return 0;
}

API void emu_detach(void) {
    attached = 0;
    unmap_if_unused();
}

/* The path of the card this process maps (serves, drives or inspects), or "" for none. */
API const char *emu_mapped_path(void) { return card ? mapped_path : ""; }
