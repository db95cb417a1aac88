/* The bare C sleeper of bench/bench_gil.py: what this machine's scheduler gives a 1 kHz loop with
 * nothing in it, by RealTimeClock's own method (railc_hil/runtime/loop.py): absolute deadlines
 * t0 + k Ts on CLOCK_MONOTONIC, a sleep until `spin` before each, then a busy wait. Prints one
 * line "fifo F overruns N" (N: ticks already late when their wait began, which run at once, as
 * RealTimeClock's overruns), then one lateness per tick in nanoseconds.
 *
 *     sleeper PERIOD_NS TICKS SPIN_NS PRIORITY   (PRIORITY > 0: SCHED_FIFO, when allowed)
 */
#define _GNU_SOURCE
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static long long now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long long)t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: sleeper PERIOD_NS TICKS SPIN_NS PRIORITY\n");
        return 2;
    }
    long long period = atoll(argv[1]), ticks = atoll(argv[2]), spin = atoll(argv[3]);
    int priority = atoi(argv[4]), fifo = 0;
    long long overruns = 0;
    if (priority > 0) {
        struct sched_param p = {.sched_priority = priority};
        fifo = sched_setscheduler(0, SCHED_FIFO, &p) == 0;
    }
    long long *late = malloc(sizeof(long long) * (size_t)ticks);
    if (late == NULL)
        return 1;
    long long next = now_ns() + period;
    for (long long k = 0; k < ticks; k++) {
        long long deadline = next, t = now_ns();
        next += period;
        if (t > deadline)
            overruns++;
        else if (t < deadline - spin) {
            long long wake = deadline - spin;
            struct timespec at = {.tv_sec = wake / 1000000000LL, .tv_nsec = wake % 1000000000LL};
            clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &at, NULL);
        }
        while ((t = now_ns()) < deadline)
            ;
        late[k] = t - deadline;
    }
    printf("fifo %d overruns %lld\n", fifo, overruns);
    for (long long k = 0; k < ticks; k++)
        printf("%lld\n", late[k]);
    free(late);
    return 0;
}
