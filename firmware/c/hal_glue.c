/* The part of the HAL that is C on the host too: formatting a log line, and the hang guard of
 * the child-process mode. Every other cb_* call is answered by the simulator (cffi's
 * extern "Python+C" functions of the same module). */
#define _POSIX_C_SOURCE 200809L
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <sys/time.h>
#include <unistd.h>

#include "canbench_hal.h"

#define CB_LOG_LINE_MAX 256
#define CB_GUARD_NAME_MAX 120
#define CB_HANG_EXIT 3

void cb_log(const char *format, ...) {
    char line[CB_LOG_LINE_MAX];
    va_list args;
    va_start(args, format);
    vsnprintf(line, sizeof line, format, args);
    va_end(args);
    cb_log_write(line);
}

/* -- hang guard: a call into the firmware that outlives its wall-clock allowance ends the
 * (child) process with the task's name on stderr; a signal handler, so it fires even while
 * the firmware spins in a loop that never returns to the simulator. */
void cb__guard_arm(const char *name, double seconds);
void cb__guard_disarm(void);

static char guard_line[CB_GUARD_NAME_MAX + 32];
static size_t guard_length;
static int guard_installed;

static void on_hang(int signal_number) {
    (void)signal_number;
    ssize_t written = write(STDERR_FILENO, guard_line, guard_length);
    (void)written;
    _exit(CB_HANG_EXIT);
}

void cb__guard_arm(const char *name, double seconds) {
    struct itimerval timer = {{0, 0}, {0, 0}};
    if (!guard_installed) {
        struct sigaction action;
        memset(&action, 0, sizeof action);
        action.sa_handler = on_hang;
        sigaction(SIGALRM, &action, NULL);
        guard_installed = 1;
    }
    snprintf(guard_line, sizeof guard_line, "\ncanbench-hang: %.*s\n", CB_GUARD_NAME_MAX, name);
    guard_length = strlen(guard_line);
    timer.it_value.tv_sec = (time_t)seconds;
    timer.it_value.tv_usec = (suseconds_t)((seconds - (double)(time_t)seconds) * 1e6);
    if (timer.it_value.tv_sec == 0 && timer.it_value.tv_usec == 0) timer.it_value.tv_usec = 1;
    setitimer(ITIMER_REAL, &timer, NULL);
}

void cb__guard_disarm(void) {
    struct itimerval timer = {{0, 0}, {0, 0}};
    setitimer(ITIMER_REAL, &timer, NULL);
}
