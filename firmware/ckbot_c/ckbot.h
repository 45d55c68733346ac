/* The CKBot module firmware in C (servo and wheel, one image): state, parameters, stages.
 *
 * A port of the Python reference (firmware/ckbot/) against canbench_hal.h, with its own small
 * services (ckbot_services.c, ckbot_sdo.c): NMT, heartbeat with CKBot's tail, the command
 * message (RPDO1 0x100 + id), the status message (TPDO3 0x380 + id on its event timer), SYNC
 * length check, EMCY, and expedited SDO of the objects in ckbot_sdo.c. The arithmetic follows
 * the Python line by line, in the same order, so that the frames come out the same. */
#ifndef CKBOT_H
#define CKBOT_H

#include <stdbool.h>
#include <stdint.h>

#include "canbench_hal.h"

/* -- protocol (firmware/ckbot/protocol.py) ------------------------------------------------ */
#define CK_NMT_ID 0x000u
#define CK_SYNC_ID 0x080u
#define CK_EMCY_BASE 0x080u
#define CK_COMMAND_BASE 0x100u
#define CK_STATUS_BASE 0x380u
#define CK_SDO_TX_BASE 0x580u
#define CK_SDO_RX_BASE 0x600u
#define CK_HEARTBEAT_BASE 0x700u
#define CK_POSITION_LIMIT_CDEG 9000
#define CK_SLACK_CDEG 9001
#define CK_SPEED_LIMIT 9000
#define CK_SPEED_UNITS_PER_RPM 45.0
#define CK_COMMAND_DLC 2

enum ck_kind { CK_SERVO = 0x01, CK_WHEEL = 0x02 };
enum ck_mode { CK_MODE_POSITION = 0, CK_MODE_SLACK = 1, CK_MODE_MOTOR = 2 };
enum ck_error_flag {
    CK_POT_OPEN = 0x01,
    CK_POT_NOISY = 0x02,
    CK_TORQUE_LIMIT = 0x04,
    CK_COMMAND_REFUSED = 0x08,
    CK_POT_FAULTS = 0x03
};
enum ck_nmt_state {
    CK_INITIALISING = 0x00,
    CK_STOPPED = 0x04,
    CK_OPERATIONAL = 0x05,
    CK_PRE_OPERATIONAL = 0x7F
};
enum ck_emcy_code {
    CK_EMCY_NO_ERROR = 0x0000,
    CK_EMCY_PARAMETER = 0x6320,
    CK_EMCY_SENSOR = 0x7300,
    CK_EMCY_PDO_TOO_SHORT = 0x8210,
    CK_EMCY_PDO_TOO_LONG = 0x8220,
    CK_EMCY_SYNC_LENGTH = 0x8240
};
#define CK_REGISTER_GENERIC 0x01u
#define CK_REGISTER_COMMUNICATION 0x10u

/* identity (ckbot_module.eds 0x1018:01..03) */
#define VENDOR_ID 0x0000CB01u
#define PRODUCT_CODE 0x0000CB03u
#define REVISION 0x00010001u

/* SDO abort codes (CiA 301) */
#define CK_ABORT_COMMAND_SPECIFIER 0x05040001u
#define CK_ABORT_WRITE_TO_READ_ONLY 0x06010002u
#define CK_ABORT_NO_OBJECT 0x06020000u
#define CK_ABORT_LENGTH_MISMATCH 0x06070010u
#define CK_ABORT_NO_SUB_INDEX 0x06090011u
#define CK_ABORT_VALUE_TOO_HIGH 0x06090031u
#define CK_ABORT_VALUE_TOO_LOW 0x06090032u
#define CK_ABORT_DEVICE_STATE 0x08000022u

/* -- parameters (firmware/ckbot/config.toml, given by the bench through cb_config_*) -------- */
typedef struct {
    double loop_period_s, loop_cost_s, torque_filter_alpha;
    int64_t position_limit_cdeg;
    char servo_type[5], wheel_type[5];
    double pot_volts_at_min_v, pot_volts_at_max_v, pot_angle_min_deg, pot_angle_max_deg;
    double pot_valid_margin_v, pot_noise_limit_v, pot_noise_alpha, pot_max_step_v;
    int64_t pot_fault_samples;
    double speed_filter_alpha, kp_nm_per_rad, kd_nm_s_per_rad;
    double servo_torque_limit_nm, servo_torque_limit_max_nm, servo_stall_torque_nm;
    double servo_torque_per_amp, servo_current_offset_v, servo_current_gain_v_a;
    int64_t counts_per_rev;
    double no_load_speed_rad_s, kp_duty_per_rad, tracking_window_rad, speed_window_s;
    double wheel_torque_limit_nm, wheel_torque_limit_max_nm, wheel_stall_torque_nm;
    double wheel_torque_per_amp, wheel_current_offset_v, wheel_current_gain_v_a;
    int64_t heartbeat_default_ms;
} ck_params;

/* -- loop stages (ckbot_control.c) ---------------------------------------------------------- */
typedef struct {
    double duty;
    bool enabled, torque_limited;
} ck_demand;

typedef struct {
    double low_v, high_v, history[3], noise_v;
    int history_len;
    int64_t bad_samples;
    uint8_t faults;
    bool valid;
} ck_pot_monitor;

typedef struct {
    double offset_v, gain_v_a, torque_per_amp, alpha, current_a, torque_nm;
} ck_torque_sense;

typedef struct {
    double kp, kd, torque_limit_nm, angle_rad, speed_rad_s;
    bool has_angle;
} ck_position_loop;

#define CK_SPEED_WINDOW_MAX 64
typedef struct {
    double rad_per_count, torque_limit_nm, angle_rad, reference_rad, speed_rad_s;
    double recent[CK_SPEED_WINDOW_MAX + 1];
    int recent_len, recent_max;
    bool has_reference;
} ck_speed_loop;

/* -- communication state (ckbot_services.c) ------------------------------------------------- */
#define CK_EMCY_ACTIVE_MAX 8
typedef struct {
    uint16_t codes[CK_EMCY_ACTIVE_MAX];
    uint8_t bits[CK_EMCY_ACTIVE_MAX];
    int count;
    bool enabled;
} ck_emcy;

typedef struct {
    uint8_t nmt_state;
    bool halted;
    double heartbeat_period_s, heartbeat_next_s;
    bool heartbeat_armed;
    uint16_t heartbeat_ms;       /* 0x1017 */
    uint16_t status_timer_ms;    /* 0x1802:05 */
    double status_timer_s, status_next_s;
    uint8_t error_behaviour;     /* 0x1029:01 */
    uint16_t rpdo_length_error;
    int16_t process_command;     /* 0x2100 as last written */
    uint32_t rejected_frames;
    ck_emcy emcy;
} ck_comm;

/* -- the module ----------------------------------------------------------------------------- */
typedef struct {
    ck_params p;
    uint8_t node_id;
    enum ck_kind kind;
    int can, pwm, enable, current_adc, pot_adc, encoder;
    ck_pot_monitor monitor;
    ck_torque_sense torque;
    ck_position_loop position;
    ck_speed_loop speed;
    enum ck_mode mode;
    int32_t position_min_cdeg, position_max_cdeg, target_cdeg, speed_units;
    uint8_t errors;
    uint32_t refused_commands;
    ck_comm comm;
} ck_module;

extern ck_module ck; /* the module's RAM: one module per MCU */

/* ckbot_control.c */
void ck_pot_clear(ck_pot_monitor *m);
uint8_t ck_pot_update(ck_pot_monitor *m, const ck_params *p, double volts);
double ck_pot_angle_rad(const ck_params *p, double volts);
double ck_torque_update(ck_torque_sense *t, double volts);
void ck_position_estimate(ck_position_loop *l, const ck_params *p, double angle_rad);
ck_demand ck_position_control(const ck_position_loop *l, const ck_params *p, double target_rad,
                              double measured_torque_nm);
void ck_speed_init(ck_speed_loop *l, const ck_params *p);
void ck_speed_estimate(ck_speed_loop *l, const ck_params *p, int32_t count);
ck_demand ck_speed_control(ck_speed_loop *l, const ck_params *p, double speed_rad_s,
                           double measured_torque_nm);
double ck_py_min(double a, double b);
double ck_py_max(double a, double b);
int32_t ck_clamp_i16(double value);
double ck_radians(double degrees);
double ck_degrees(double radians);
double ck_rad_s_per_speed_unit(void);

/* ckbot_services.c */
double ck_now_s(void);
void ck_reject(void); /* a frame refused by rule */
void ck_refuse(void); /* a command the application refused */
void ck_comm_init(void);
void ck_comm_poll(void);
void ck_send(uint32_t id, const uint8_t *data, uint8_t dlc);
void ck_emcy_signal(uint16_t code, uint8_t bits, uint8_t source, int32_t detail);
void ck_emcy_clear(uint16_t code);
uint8_t ck_error_register(void);

void ck_set_heartbeat_ms(uint16_t ms);
void ck_set_status_timer_ms(uint16_t ms);

/* ckbot_sdo.c */
void ck_sdo_request(const cb_frame *frame);

/* ckbot_module.c: what the services call back */
void ck_on_nmt_state(uint8_t state);
void ck_on_command(int16_t value, bool *refused);
void ck_publish_status(uint8_t payload[6]);
void ck_on_reset_communication(void);
uint32_t ck_read_object(uint16_t index, uint8_t sub, int64_t *value, uint8_t *text);
uint32_t ck_write_object(uint16_t index, uint8_t sub, int64_t value);

#endif
