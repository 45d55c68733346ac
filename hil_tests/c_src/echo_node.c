/* A small node for the C HAL's tests: counts on 0x321 every 10 ms, echoes frames received on
 * 0x200..0x20F as id + 0x100 from its RX interrupt, mirrors the "level" GPIO and logs a line
 * per second. Its PWM follows the ADC "sense" (volts / 3.3 as duty). */
#include <string.h>

#include "canbench_hal.h"

static int can_bus = -1;
static int sense = -1;
static int motor = -1;
static uint32_t counter;          /* .bss: zero at every boot */
static uint32_t boots_seen = 100; /* .data: 100 at every boot */
static int64_t step_id = 0;

static void on_frame(const cb_frame *frame) {
    cb_frame echo = *frame;
    echo.id = frame->id + 0x100;
    cb_can_send(can_bus, &echo);
}

static void tick(void) {
    cb_frame frame = {.id = 0x321, .dlc = 8};
    counter++;
    memcpy(frame.data, &counter, sizeof counter);
    memcpy(frame.data + 4, &boots_seen, sizeof boots_seen);
    cb_can_send(can_bus, &frame);
    if (sense >= 0 && motor >= 0) {
        cb_pwm_set_duty(motor, cb_adc_read_volts(sense) / 3.3);
    }
    if (counter % 100 == 0) {
        cb_log("tick %u at %llu ns, random %08x", (unsigned)counter,
               (unsigned long long)cb_now_ns(), (unsigned)cb_random_u32());
    }
    cb_watchdog_kick();
}

void cb_main(void) {
    cb_can_filter filter = {.id = 0x200, .mask = 0x7F0, .extended = false};
    boots_seen++;
    can_bus = cb_can_open(NULL);
    sense = cb_adc_open("sense");
    motor = cb_pwm_open("motor");
    cb_config_int("step_id", &step_id);
    cb_can_set_filters(can_bus, &filter, 1);
    cb_can_on_receive(can_bus, on_frame);
    cb_watchdog_start(50000000);
    cb_every("tick", 10000000, 0, 0, 100000, tick);
    cb_log("boot, cause %d", (int)cb_reset_cause_get());
}
