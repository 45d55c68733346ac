/* A node with a deliberate bug for the sanitizer test: on its fifth tick it writes one element
 * past the end of a heap buffer (with -DCB_TEST_HANG it spins forever instead). */
#include <stdlib.h>

#include "canbench_hal.h"

static int ticks;
static int *samples;

static void tick(void) {
    ticks++;
#ifdef CB_TEST_HANG
    if (ticks == 5) {
        volatile int spin = 1;
        while (spin) {
        }
    }
#else
    if (ticks == 5) {
        samples[8] = ticks; /* the bug: samples holds 8 ints */
    }
#endif
    cb_log("tick %d", ticks);
}

void cb_main(void) {
    samples = malloc(8 * sizeof *samples);
    cb_every("tick", 1000000, 0, 0, 0, tick);
}
