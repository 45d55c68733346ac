/* The CKBot module application (firmware/ckbot/module_app.py in C): boot, the control loop,
 * the command message, the status message and the object dictionary's hooks.
 *
 * Board (names of the HAL): adc "current", pwm "motor", gpio "enable", and adc "pot" (servo)
 * or qdec "encoder" (wheel); the hardware present selects the kind. Configuration (cb_config):
 * "node_id" and every value of firmware/ckbot/config.toml as "section.key". */
#include <math.h>
#include <string.h>

#include "ckbot.h"

ck_module ck;

static const ck_demand SLACK = {0.0, false, false};

/* -- configuration ------------------------------------------------------------------------- */
static bool config_ok = true;

static double cfg_double(const char *key) {
    double value = 0.0;
    if (cb_config_double(key, &value) != CB_OK) {
        cb_log("config %s missing", key);
        config_ok = false;
    }
    return value;
}

static int64_t cfg_int(const char *key) {
    int64_t value = 0;
    if (cb_config_int(key, &value) != CB_OK) {
        cb_log("config %s missing", key);
        config_ok = false;
    }
    return value;
}

static void cfg_type(const char *key, char out[5]) {
    if (cb_config_string(key, out, 5) != CB_OK || strlen(out) != 4) {
        cb_log("config %s must be 4 characters", key);
        config_ok = false;
    }
}

static void load_params(ck_params *p) {
    p->loop_period_s = cfg_double("module.loop_period_s");
    p->loop_cost_s = cfg_double("module.loop_cost_s");
    p->torque_filter_alpha = cfg_double("module.torque_filter_alpha");
    p->position_limit_cdeg = cfg_int("module.position_limit_cdeg");
    p->heartbeat_default_ms = cfg_int("eds.producer_heartbeat_ms");
    cfg_type("servo.type_string", p->servo_type);
    p->pot_volts_at_min_v = cfg_double("servo.pot_volts_at_min_v");
    p->pot_volts_at_max_v = cfg_double("servo.pot_volts_at_max_v");
    p->pot_angle_min_deg = cfg_double("servo.pot_angle_min_deg");
    p->pot_angle_max_deg = cfg_double("servo.pot_angle_max_deg");
    p->pot_valid_margin_v = cfg_double("servo.pot_valid_margin_v");
    p->pot_fault_samples = cfg_int("servo.pot_fault_samples");
    p->pot_noise_limit_v = cfg_double("servo.pot_noise_limit_v");
    p->pot_noise_alpha = cfg_double("servo.pot_noise_alpha");
    p->pot_max_step_v = cfg_double("servo.pot_max_step_v");
    p->speed_filter_alpha = cfg_double("servo.speed_filter_alpha");
    p->kp_nm_per_rad = cfg_double("servo.kp_nm_per_rad");
    p->kd_nm_s_per_rad = cfg_double("servo.kd_nm_s_per_rad");
    p->servo_torque_limit_nm = cfg_double("servo.torque_limit_nm");
    p->servo_torque_limit_max_nm = cfg_double("servo.torque_limit_max_nm");
    p->servo_stall_torque_nm = cfg_double("servo.stall_torque_nm");
    p->servo_torque_per_amp = cfg_double("servo.torque_per_amp_nm_a");
    p->servo_current_offset_v = cfg_double("servo.current_offset_v");
    p->servo_current_gain_v_a = cfg_double("servo.current_gain_v_a");
    cfg_type("wheel.type_string", p->wheel_type);
    p->counts_per_rev = cfg_int("wheel.counts_per_rev");
    p->no_load_speed_rad_s = cfg_double("wheel.no_load_speed_rad_s");
    p->kp_duty_per_rad = cfg_double("wheel.kp_duty_per_rad");
    p->tracking_window_rad = cfg_double("wheel.tracking_window_rad");
    p->speed_window_s = cfg_double("wheel.speed_window_s");
    p->wheel_torque_limit_nm = cfg_double("wheel.torque_limit_nm");
    p->wheel_torque_limit_max_nm = cfg_double("wheel.torque_limit_max_nm");
    p->wheel_stall_torque_nm = cfg_double("wheel.stall_torque_nm");
    p->wheel_torque_per_amp = cfg_double("wheel.torque_per_amp_nm_a");
    p->wheel_current_offset_v = cfg_double("wheel.current_offset_v");
    p->wheel_current_gain_v_a = cfg_double("wheel.current_gain_v_a");
}

/* -- actions --------------------------------------------------------------------------------- */
static void set_target(int32_t cdeg) {
    ck.target_cdeg = (int32_t)ck_py_max(ck.position_min_cdeg, ck_py_min(ck.position_max_cdeg, cdeg));
    ck.mode = CK_MODE_POSITION;
}

static void accepted(void) {
    ck.errors &= (uint8_t)~CK_COMMAND_REFUSED;
    ck_emcy_clear(CK_EMCY_PARAMETER);
}

void ck_on_command(int16_t value, bool *refused) {
    if (value == CK_SLACK_CDEG) {
        accepted();
        ck.mode = CK_MODE_SLACK;
    } else if (ck.kind == CK_WHEEL) {
        if (value < -CK_SPEED_LIMIT || value > CK_SPEED_LIMIT) {
            ck.errors |= CK_COMMAND_REFUSED;
            ck_emcy_signal(CK_EMCY_PARAMETER, CK_REGISTER_GENERIC, 0, value);
            ck_refuse();
            *refused = true;
            return;
        }
        accepted();
        ck.speed_units = value;
        ck.mode = CK_MODE_MOTOR;
    } else if (ck.monitor.faults) {
        ck_refuse(); /* no position loop without a pot; the EMCY already said so */
        *refused = true;
    } else {
        accepted();
        int32_t clamped = value > CK_POSITION_LIMIT_CDEG    ? CK_POSITION_LIMIT_CDEG
                          : value < -CK_POSITION_LIMIT_CDEG ? -CK_POSITION_LIMIT_CDEG
                                                            : value;
        set_target(clamped);
    }
}

void ck_on_nmt_state(uint8_t state) {
    if (state == CK_STOPPED) ck.mode = CK_MODE_SLACK;
}

void ck_on_reset_communication(void) {}

/* -- the control loop -------------------------------------------------------------------------- */
static void on_pot_fault(uint8_t new_faults) {
    ck.errors |= new_faults;
    ck.mode = CK_MODE_SLACK;
    ck_emcy_signal(CK_EMCY_SENSOR, CK_REGISTER_GENERIC, (uint8_t)(ck.errors & CK_POT_FAULTS), 0);
}

static ck_demand servo_step(double torque_nm) {
    double volts = cb_adc_read_volts(ck.pot_adc);
    uint8_t new_faults = ck_pot_update(&ck.monitor, &ck.p, volts);
    if (new_faults) on_pot_fault(new_faults);
    if (ck.monitor.faults) {
        ck.position.has_angle = false; /* after a sensor fault the old angle means nothing */
        ck.position.speed_rad_s = 0.0;
        return SLACK;
    }
    if (!ck.monitor.valid) return SLACK;
    ck_position_estimate(&ck.position, &ck.p, ck_pot_angle_rad(&ck.p, volts));
    if (ck.mode != CK_MODE_POSITION) return SLACK;
    return ck_position_control(&ck.position, &ck.p, ck_radians(ck.target_cdeg / 100.0), torque_nm);
}

static ck_demand wheel_step(double torque_nm) {
    ck_speed_estimate(&ck.speed, &ck.p, cb_qdec_read(ck.encoder));
    if (ck.mode != CK_MODE_MOTOR) {
        ck.speed.has_reference = false;
        return SLACK;
    }
    return ck_speed_control(&ck.speed, &ck.p, ck.speed_units * ck_rad_s_per_speed_unit(),
                            torque_nm);
}

static void drive(ck_demand demand) {
    if (!demand.enabled) {
        cb_pwm_set_duty(ck.pwm, 0.0);
        cb_gpio_write(ck.enable, false);
        return;
    }
    cb_pwm_set_duty(ck.pwm, demand.duty);
    cb_gpio_write(ck.enable, true);
}

/* One loop: communicate; sample sensors; check; estimate; control; drive. */
static void control_step(void) {
    ck_comm_poll();
    if (ck.comm.halted) return; /* an NMT reset node: this boot is over */
    double torque_nm = ck_torque_update(&ck.torque, cb_adc_read_volts(ck.current_adc));
    ck_demand demand = ck.kind == CK_SERVO ? servo_step(torque_nm) : wheel_step(torque_nm);
    if (ck.comm.nmt_state != CK_OPERATIONAL) demand = SLACK;
    if (demand.torque_limited) ck.errors |= CK_TORQUE_LIMIT;
    else ck.errors &= (uint8_t)~CK_TORQUE_LIMIT;
    drive(demand);
}

/* -- status (TPDO3) ------------------------------------------------------------------------------ */
static int32_t measured_value(void) {
    if (ck.kind == CK_WHEEL) return ck_clamp_i16(ck.speed.speed_rad_s / ck_rad_s_per_speed_unit());
    if (!ck.position.has_angle) return CK_SLACK_CDEG;
    return ck_clamp_i16(ck_degrees(ck.position.angle_rad) * 100.0);
}

void ck_publish_status(uint8_t payload[6]) {
    int32_t value = measured_value();
    int32_t torque = ck_clamp_i16(ck.torque.torque_nm * 1000.0);
    payload[0] = (uint8_t)value;
    payload[1] = (uint8_t)((uint32_t)value >> 8);
    payload[2] = (uint8_t)torque;
    payload[3] = (uint8_t)((uint32_t)torque >> 8);
    payload[4] = (uint8_t)ck.mode;
    payload[5] = ck.errors;
}

/* -- object dictionary hooks (the SDO server's reads and writes) ----------------------------------- */
static double torque_limit_max_nm(void) {
    return ck.kind == CK_SERVO ? ck.p.servo_torque_limit_max_nm : ck.p.wheel_torque_limit_max_nm;
}

static double *loop_torque_limit(void) {
    return ck.kind == CK_SERVO ? &ck.position.torque_limit_nm : &ck.speed.torque_limit_nm;
}

static uint32_t read_position(int64_t *value) {
    if (ck.kind == CK_WHEEL) {
        double degrees = fmod(ck_degrees(ck.speed.angle_rad), 360.0);
        if (degrees < 0.0) degrees += 360.0; /* Python's %: the sign of the divisor */
        *value = ck_clamp_i16((degrees >= 180.0 ? degrees - 360.0 : degrees) * 100.0);
        return 0;
    }
    if (ck.monitor.faults || !ck.position.has_angle) return CK_ABORT_DEVICE_STATE;
    *value = ck_clamp_i16(ck_degrees(ck.position.angle_rad) * 100.0);
    return 0;
}

uint32_t ck_read_object(uint16_t index, uint8_t sub, int64_t *value, uint8_t *text) {
    bool servo = ck.kind == CK_SERVO;
    switch (index) {
    case 0x1000: memcpy(text, servo ? ck.p.servo_type : ck.p.wheel_type, 4); return 0;
    case 0x1001: *value = ck_error_register(); return 0;
    case 0x1017: *value = ck.comm.heartbeat_ms; return 0;
    case 0x1018: {
        const int64_t identity[5] = {4, VENDOR_ID, PRODUCT_CODE, REVISION, 0};
        *value = identity[sub];
        return 0;
    }
    case 0x1029: *value = sub == 0 ? 1 : ck.comm.error_behaviour; return 0;
    case 0x1050:
        if (!servo) return CK_ABORT_DEVICE_STATE;
        *value = ck.mode == CK_MODE_SLACK ? CK_SLACK_CDEG : ck.target_cdeg;
        return 0;
    case 0x1051: return read_position(value);
    case 0x1052: *value = ck_clamp_i16(ck.torque.torque_nm * 1000.0); return 0;
    case 0x1053: *value = ck_clamp_i16(ck.torque.current_a * 1000.0); return 0;
    case 0x1054: *value = (int64_t)nearbyint(*loop_torque_limit() * 1000.0); return 0;
    case 0x1055: if (!servo) return CK_ABORT_DEVICE_STATE; *value = ck.position_min_cdeg; return 0;
    case 0x1056: if (!servo) return CK_ABORT_DEVICE_STATE; *value = ck.position_max_cdeg; return 0;
    case 0x1057:
        if (!servo) return CK_ABORT_DEVICE_STATE;
        *value = (int64_t)nearbyint(ck.position.kp * 1e3);
        return 0;
    case 0x1058:
        if (!servo) return CK_ABORT_DEVICE_STATE;
        *value = (int64_t)nearbyint(ck.position.kd * 1e3);
        return 0;
    case 0x1060: *value = ck.mode; return 0;
    case 0x1061: *value = ck.speed_units; return 0;
    case 0x1062: {
        double speed = servo ? ck.position.speed_rad_s : ck.speed.speed_rad_s;
        *value = ck_clamp_i16(speed / ck_rad_s_per_speed_unit());
        return 0;
    }
    case 0x1070: *value = ck.errors; return 0;
    case 0x1071: *value = ck.comm.rejected_frames + ck.refused_commands; return 0;
    case 0x1802: *value = sub == 0 ? 5 : ck.comm.status_timer_ms; return 0;
    case 0x2100: *value = ck.comm.process_command; return 0;
    case 0x2101: *value = measured_value(); return 0;
    default: return CK_ABORT_NO_OBJECT;
    }
}

static uint32_t write_mode(int64_t value) {
    bool servo = ck.kind == CK_SERVO;
    if (value == CK_MODE_MOTOR && servo) return CK_ABORT_DEVICE_STATE;
    if (value == CK_MODE_POSITION && !servo) return CK_ABORT_DEVICE_STATE;
    if (value == CK_MODE_POSITION && ck.monitor.faults) return CK_ABORT_DEVICE_STATE;
    if (value == CK_MODE_POSITION && ck.position.has_angle) {
        set_target(ck_clamp_i16(ck_degrees(ck.position.angle_rad) * 100.0));
    }
    ck.mode = (enum ck_mode)value;
    return 0;
}

static uint32_t write_limits(uint16_t index, int32_t value) {
    if (ck.kind != CK_SERVO) return CK_ABORT_DEVICE_STATE;
    if (index == 0x1055) {
        if (value > ck.position_max_cdeg) return CK_ABORT_VALUE_TOO_HIGH;
        ck.position_min_cdeg = value;
        ck.target_cdeg = value > ck.target_cdeg ? value : ck.target_cdeg;
    } else {
        if (value < ck.position_min_cdeg) return CK_ABORT_VALUE_TOO_LOW;
        ck.position_max_cdeg = value;
        ck.target_cdeg = value < ck.target_cdeg ? value : ck.target_cdeg;
    }
    return 0;
}

uint32_t ck_write_object(uint16_t index, uint8_t sub, int64_t value) {
    bool servo = ck.kind == CK_SERVO;
    switch (index) {
    case 0x1017:
        if (value > 0 && value < 50) return CK_ABORT_VALUE_TOO_LOW; /* the 250 kbit/s wire */
        ck_set_heartbeat_ms((uint16_t)value);
        return 0;
    case 0x1029: ck.comm.error_behaviour = (uint8_t)value; return 0;
    case 0x1050:
        if (!servo) return CK_ABORT_DEVICE_STATE;
        if (value == CK_SLACK_CDEG) {
            ck.mode = CK_MODE_SLACK;
            return 0;
        }
        if (ck.monitor.faults) return CK_ABORT_DEVICE_STATE;
        set_target((int32_t)value);
        return 0;
    case 0x1054:
        if (value > (int64_t)nearbyint(torque_limit_max_nm() * 1000.0)) return CK_ABORT_VALUE_TOO_HIGH;
        *loop_torque_limit() = value / 1000.0;
        return 0;
    case 0x1055:
    case 0x1056: return write_limits(index, (int32_t)value);
    case 0x1057:
    case 0x1058:
        if (!servo) return CK_ABORT_DEVICE_STATE;
        if (index == 0x1057) ck.position.kp = value / 1000.0;
        else ck.position.kd = value / 1000.0;
        return 0;
    case 0x1060: return write_mode(value);
    case 0x1061:
        if (servo) return CK_ABORT_DEVICE_STATE; /* hard stops: no motor mode */
        ck.speed_units = (int32_t)value;
        ck.mode = CK_MODE_MOTOR;
        return 0;
    case 0x1070: /* writing 0 clears latched faults; a pot still broken is declared again */
        ck.errors = 0;
        if (servo) ck_pot_clear(&ck.monitor);
        ck_emcy_clear(CK_EMCY_SENSOR);
        return 0;
    case 0x1802:
        if (value > 0 && value < 5) return CK_ABORT_VALUE_TOO_LOW;
        ck_set_status_timer_ms((uint16_t)value);
        return 0;
    case 0x2100: {
        bool refused = false;
        ck_on_command((int16_t)value, &refused);
        if (refused) return CK_ABORT_DEVICE_STATE;
        ck.comm.process_command = (int16_t)value;
        return 0;
    }
    default: (void)sub; return CK_ABORT_WRITE_TO_READ_ONLY;
    }
}

/* -- boot ------------------------------------------------------------------------------------------- */
static bool open_board(void) {
    ck.can = cb_can_open(NULL);
    ck.pwm = cb_pwm_open("motor");
    ck.enable = cb_gpio_open("enable");
    ck.current_adc = cb_adc_open("current");
    ck.pot_adc = cb_adc_open("pot");
    ck.encoder = cb_qdec_open("encoder");
    ck.kind = ck.pot_adc >= 0 ? CK_SERVO : CK_WHEEL;
    if (ck.can < 0 || ck.pwm < 0 || ck.enable < 0 || ck.current_adc < 0) return false;
    return ck.kind == CK_SERVO || ck.encoder >= 0;
}

static void init_stages(void) {
    const ck_params *p = &ck.p;
    bool servo = ck.kind == CK_SERVO;
    ck.monitor.low_v = p->pot_volts_at_min_v - p->pot_valid_margin_v;
    ck.monitor.high_v = p->pot_volts_at_max_v + p->pot_valid_margin_v;
    ck_pot_clear(&ck.monitor);
    ck.torque.offset_v = servo ? p->servo_current_offset_v : p->wheel_current_offset_v;
    ck.torque.gain_v_a = servo ? p->servo_current_gain_v_a : p->wheel_current_gain_v_a;
    ck.torque.torque_per_amp = servo ? p->servo_torque_per_amp : p->wheel_torque_per_amp;
    ck.torque.alpha = p->torque_filter_alpha;
    ck.position.kp = p->kp_nm_per_rad;
    ck.position.kd = p->kd_nm_s_per_rad;
    ck.position.torque_limit_nm = p->servo_torque_limit_nm;
    ck_speed_init(&ck.speed, p);
    ck.mode = CK_MODE_SLACK;
    ck.position_min_cdeg = (int32_t)-p->position_limit_cdeg;
    ck.position_max_cdeg = (int32_t)p->position_limit_cdeg;
    ck.comm.process_command = CK_SLACK_CDEG;
}

void cb_main(void) {
    int64_t node_id = 0;
    load_params(&ck.p);
    if (cb_config_int("node_id", &node_id) != CB_OK || node_id < 1 || node_id > 127) {
        cb_fault("CKBot node id must be 1..127");
        return;
    }
    if (!config_ok || !open_board()) {
        cb_fault("CKBot module: incomplete configuration or board");
        return;
    }
    ck.node_id = (uint8_t)node_id;
    init_stages();
    ck_comm_init();
    uint64_t period_ns = (uint64_t)nearbyint(ck.p.loop_period_s * 1e9);
    uint64_t cost_ns = (uint64_t)nearbyint(ck.p.loop_cost_s * 1e9);
    cb_every("control", period_ns, 0, 0, cost_ns, control_step);
}
