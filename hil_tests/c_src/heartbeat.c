/* heartbeat.c: your firmware, written against the HAL header (a heartbeat every 100 ms) */
#include "canbench_hal.h"

static int can;
static int64_t node_id = 1;

static void beat(void) {
    cb_frame frame = {.id = 0x700 + (uint32_t)node_id, .dlc = 1, .data = {5}};
    cb_can_send(can, &frame);
}

void cb_main(void) {
    can = cb_can_open(NULL);
    cb_config_int("node_id", &node_id);
    cb_every("heartbeat", 100000000, 0, 0, 0, beat); /* period 100 ms, in ns */
}
