/*
 * canbench_hal.h - the C HAL of a canbench MCU: what host-built firmware is written against.
 *
 * Plain C11, no allocation. A firmware project keeps its own HAL layer (hal_adc.c, hal_can.c,
 * ...) written against these calls; on the target those files talk to registers, on the host
 * `canbench firmware build` compiles them against this header and the simulator answers every
 * call in virtual time, on the bit-timed wire and the physics plant.
 *
 * The firmware defines one function, `cb_main`: the MCU calls it at every boot (power-on and
 * each reset). It opens its peripherals, declares its tasks with `cb_every` and returns; from
 * then on the MCU's timer runs the tasks. Static RAM starts zeroed or initialised at every
 * boot, as after a reset on hardware: nothing in .data or .bss survives a reset.
 *
 * Peripherals are opened by the names the board gives them ("pot", "motor", "can0"); open
 * returns a handle >= 0 or CB_ERR_NO_DEVICE. Calls that can fail return a cb_status.
 *
 * Time is virtual and integer: nanoseconds since boot on the MCU's own oscillator (it drifts
 * with the board's crystal). Firmware needs no time(), rand() or printf(): cb_now_ns,
 * cb_random_u32 and cb_log are seeded and deterministic, so the same seed gives the same bytes.
 */
#ifndef CANBENCH_HAL_H
#define CANBENCH_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* cffi:types-begin (the simulator's build reads this block as its cdef) */

/* What a call returns: CB_OK or a negative reason. */
typedef enum cb_status {
    CB_OK = 0,
    CB_ERR_NO_DEVICE = -1,  /* no peripheral of that name, or a bad handle */
    CB_ERR_FULL = -2,       /* no free TX mailbox or queue slot: the frame was not queued */
    CB_ERR_INVALID = -3,    /* a malformed frame, a bad period or budget, a NULL pointer */
    CB_ERR_NO_KEY = -4,     /* no configuration value of that name */
    CB_ERR_TYPE = -5,       /* the configuration value is of another type */
    CB_ERR_STOPPED = -6     /* this firmware instance was reset; the call did nothing */
} cb_status;

/* Why the MCU last booted (as a reset-cause register tells it). */
typedef enum cb_reset_cause {
    CB_RESET_POWER_ON = 0,
    CB_RESET_WATCHDOG = 1,
    CB_RESET_SOFTWARE = 2, /* cb_reset, or an NMT reset node handled by cb_reset */
    CB_RESET_FAULT = 3,    /* cb_fault */
    CB_RESET_BROWN_OUT = 4,
    CB_RESET_EXTERNAL = 5  /* the reset pin, a bench's fault injection */
} cb_reset_cause;

/* Frame flags. */
enum { CB_FRAME_EXTENDED = 0x01, CB_FRAME_REMOTE = 0x02 };

/* One classic CAN frame: 11-bit id (29-bit with CB_FRAME_EXTENDED), dlc 0..8. */
typedef struct cb_frame {
    uint32_t id;
    uint8_t dlc;
    uint8_t flags;
    uint8_t data[8];
} cb_frame;

/* An acceptance filter: a frame passes when (frame.id & mask) == (id & mask) and its
 * extended flag equals `extended`. No filters set: every frame passes. */
typedef struct cb_can_filter {
    uint32_t id;
    uint32_t mask;
    bool extended;
} cb_can_filter;

typedef void (*cb_task_fn)(void);
typedef void (*cb_can_rx_fn)(const cb_frame *frame);

/* cffi:types-end */

/* cffi:services-begin (answered by the simulator; every call is one HAL access) */

/* -- tasks and time ------------------------------------------------------------------------ */
/* Declare a fixed-rate task on the MCU's timer: `step` runs every `period_ns` from boot plus
 * `offset_ns`. `budget_ns` is its time budget (0: the period); `cost_ns` what one activation
 * costs on the target: more than the budget counts an overrun, past the next activation the
 * timer skips activations. Returns a task handle >= 0, or CB_ERR_INVALID. */
int cb_every(const char *name, uint64_t period_ns, uint64_t offset_ns, uint64_t budget_ns,
             uint64_t cost_ns, cb_task_fn step);
/* Nanoseconds since this boot on the MCU's own oscillator. */
uint64_t cb_now_ns(void);

/* -- analog in, counters, outputs, GPIO ---------------------------------------------------- */
int cb_adc_open(const char *name);
int32_t cb_adc_read_counts(int adc);          /* the quantised sample, or CB_ERR_NO_DEVICE */
double cb_adc_read_volts(int adc);            /* counts * vref / full scale (0.0 if no device) */
int cb_adc_info(int adc, double *vref_v, int32_t *full_scale_counts);
int cb_qdec_open(const char *name);
int32_t cb_qdec_read(int qdec);               /* the x4 counter, wrapping like its register */
int cb_pwm_open(const char *name);
int cb_pwm_set_duty(int pwm, double duty);    /* signed duty -1..1, quantised by the timer */
int cb_dac_open(const char *name);
int cb_dac_write_volts(int dac, double volts);
int cb_gpio_open(const char *name);
int cb_gpio_write(int gpio, bool level);
int cb_gpio_read(int gpio);                   /* 0 or 1, or CB_ERR_NO_DEVICE */

/* -- CAN ------------------------------------------------------------------------------------ */
/* The CAN controller by channel name; NULL or "" is the MCU's first controller. */
int cb_can_open(const char *channel);
/* Queue a frame in a TX mailbox (the controller's mailboxes, then its TX queue): CB_OK, or
 * CB_ERR_FULL when there is no room, CB_ERR_INVALID for a malformed frame. */
int cb_can_send(int can, const cb_frame *frame);
/* Poll: take the oldest frame of the RX FIFO into *frame; 1 if one was taken, 0 if empty. */
int cb_can_receive(int can, cb_frame *frame);
/* Replace the acceptance filters (n = 0: accept everything). At most 32 filters. */
int cb_can_set_filters(int can, const cb_can_filter *filters, size_t n);
/* Receive interrupt: `on_frame` runs for each accepted frame as it arrives (NULL: polling). */
int cb_can_on_receive(int can, cb_can_rx_fn on_frame);
/* The controller's error counters and whether it is bus-off. */
int cb_can_error_counters(int can, uint32_t *tec, uint32_t *rec, bool *bus_off);

/* -- watchdog, reset, faults ---------------------------------------------------------------- */
/* Start the independent watchdog: no kick within `timeout_ns` resets the MCU. */
int cb_watchdog_start(uint64_t timeout_ns);
int cb_watchdog_kick(void);
/* A software reset. On hardware it does not return; here it returns CB_OK and every later call
 * of this instance returns CB_ERR_STOPPED: return from the task right after it. */
int cb_reset(const char *reason);
/* The firmware's fault hook (a failed assertion, a HardFault handler): the fault is recorded
 * with its reason and the MCU resets with cause CB_RESET_FAULT. Returns as cb_reset does. */
int cb_fault(const char *reason);
cb_reset_cause cb_reset_cause_get(void);

/* -- configuration, randomness, log --------------------------------------------------------- */
/* The values the bench gives this node (`CFirmware(dir, config={...})`), by name. */
int cb_config_int(const char *key, int64_t *value);
int cb_config_double(const char *key, double *value);   /* an int value is converted */
/* Copies the string with its terminating NUL; CB_ERR_FULL if `size` is too small. */
int cb_config_string(const char *key, char *buffer, size_t size);
/* 32 random bits from the run's seed (a stream per node), as a TRNG register would give. */
uint32_t cb_random_u32(void);
/* One line of the node's log (no newline needed). cb_log formats with printf's rules. */
void cb_log_write(const char *line);
/* A statistic the bench may read (as a debugger reads a counter in RAM): the latest value of
 * `name`. "rejected_frames" is the frames the firmware refused, as canbench's nodes count it. */
void cb_stat(const char *name, int64_t value);

/* cffi:services-end */

/* printf-style log line (at most 255 characters; longer lines are cut). */
void cb_log(const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 1, 2)))
#endif
    ;

/* The firmware's boot entry: defined by the firmware, called at every boot. */
void cb_main(void);

#ifdef __cplusplus
}
#endif

#endif /* CANBENCH_HAL_H */
