/* The loop stages: pot monitor, torque sense, position loop, speed loop (firmware/ckbot/
 * control.py). Each function is the Python method of the same name, operation for operation:
 * min/max keep Python's argument order, rounding is half-to-even as Python's round(). */
#include <math.h>

#include "ckbot.h"

#define CK_PI 3.141592653589793
#define CK_INT16_MAX 32767

double ck_py_min(double a, double b) { return b < a ? b : a; }
double ck_py_max(double a, double b) { return b > a ? b : a; }
double ck_radians(double degrees) { return degrees * (CK_PI / 180.0); }
double ck_degrees(double radians) { return radians * (180.0 / CK_PI); }
double ck_rad_s_per_speed_unit(void) { return 2.0 * CK_PI / 60.0 / CK_SPEED_UNITS_PER_RPM; }

/* max(-INT16_MAX, min(INT16_MAX, round(value))) */
int32_t ck_clamp_i16(double value) {
    double rounded = nearbyint(value); /* the default rounding mode: ties to even */
    if (rounded > CK_INT16_MAX) return CK_INT16_MAX;
    if (rounded < -CK_INT16_MAX) return -CK_INT16_MAX;
    return (int32_t)rounded;
}

/* -- pot monitor: open (out of window) and noisy (EMA of |2nd difference|) ------------------ */
void ck_pot_clear(ck_pot_monitor *m) {
    m->faults = 0;
    m->valid = false;
    m->bad_samples = 0;
    m->history_len = 0;
    m->noise_v = 0.0;
}

static void pot_remember(ck_pot_monitor *m, double volts) {
    if (m->history_len == 3) {
        m->history[0] = m->history[1];
        m->history[1] = m->history[2];
        m->history_len = 2;
    }
    m->history[m->history_len++] = volts;
}

uint8_t ck_pot_update(ck_pot_monitor *m, const ck_params *p, double volts) {
    uint8_t before = m->faults;
    if (!(m->low_v <= volts && volts <= m->high_v)) {
        m->valid = false;
        m->bad_samples++;
        if (m->bad_samples >= p->pot_fault_samples) m->faults |= CK_POT_OPEN;
        m->history_len = 0;
        return (uint8_t)(m->faults & ~before);
    }
    m->bad_samples = 0;
    m->valid = m->history_len == 0 ||
               fabs(volts - m->history[m->history_len - 1]) <= p->pot_max_step_v;
    pot_remember(m, volts);
    if (m->history_len == 3) {
        /* noise += alpha * (|v[k] - 2 v[k-1] + v[k-2]| - noise) */
        double second_difference_v = fabs(m->history[2] - 2.0 * m->history[1] + m->history[0]);
        m->noise_v += p->pot_noise_alpha * (second_difference_v - m->noise_v);
        if (m->noise_v > p->pot_noise_limit_v) m->faults |= CK_POT_NOISY;
    }
    return (uint8_t)(m->faults & ~before);
}

/* angle = angle_min + (v - v_min) * (angle span / volt span) */
double ck_pot_angle_rad(const ck_params *p, double volts) {
    double span_rad = ck_radians(p->pot_angle_max_deg - p->pot_angle_min_deg);
    double rad_per_volt = span_rad / (p->pot_volts_at_max_v - p->pot_volts_at_min_v);
    return ck_radians(p->pot_angle_min_deg) + (volts - p->pot_volts_at_min_v) * rad_per_volt;
}

/* tau = k_tau * (v - v0) / gain, EMA-filtered */
double ck_torque_update(ck_torque_sense *t, double volts) {
    double current_a = (volts - t->offset_v) / t->gain_v_a;
    t->current_a += t->alpha * (current_a - t->current_a);
    t->torque_nm = t->torque_per_amp * t->current_a;
    return t->torque_nm;
}

/* -- position loop: torque-limited PD with the current foldback ------------------------------ */
void ck_position_estimate(ck_position_loop *l, const ck_params *p, double angle_rad) {
    if (l->has_angle) {
        double raw = (angle_rad - l->angle_rad) / p->loop_period_s;
        l->speed_rad_s += p->speed_filter_alpha * (raw - l->speed_rad_s);
    }
    l->angle_rad = angle_rad;
    l->has_angle = true;
}

static ck_demand demand(double duty, bool limited) {
    ck_demand d = {ck_py_max(-1.0, ck_py_min(1.0, duty)), true, limited};
    return d;
}

ck_demand ck_position_control(const ck_position_loop *l, const ck_params *p, double target_rad,
                              double measured_torque_nm) {
    static const ck_demand slack = {0.0, false, false};
    if (!l->has_angle) return slack;
    double demand_nm = l->kp * (target_rad - l->angle_rad);
    demand_nm -= l->kd * l->speed_rad_s;
    double limit = l->torque_limit_nm;
    bool limited = fabs(demand_nm) > limit;
    demand_nm = ck_py_max(-limit, ck_py_min(limit, demand_nm));
    double duty = demand_nm / p->servo_stall_torque_nm;
    if (demand_nm != 0.0 && measured_torque_nm * demand_nm > 0.0) {
        double excess_nm = fabs(measured_torque_nm) - limit;
        if (excess_nm > 0.0) {
            duty -= copysign(excess_nm / p->servo_stall_torque_nm, demand_nm);
            limited = true;
        }
    }
    return demand(duty, limited);
}

/* -- speed loop: feed-forward plus the lag of a reference angle --------------------------------- */
void ck_speed_init(ck_speed_loop *l, const ck_params *p) {
    double window = nearbyint(p->speed_window_s / p->loop_period_s);
    int samples = window < 1.0 ? 1 : (int)window;
    if (samples > CK_SPEED_WINDOW_MAX) samples = CK_SPEED_WINDOW_MAX;
    l->rad_per_count = 2.0 * CK_PI / (double)p->counts_per_rev;
    l->torque_limit_nm = p->wheel_torque_limit_nm;
    l->recent_max = samples + 1;
    l->recent_len = 0;
    l->has_reference = false;
    l->angle_rad = 0.0;
    l->speed_rad_s = 0.0;
}

/* omega = (theta[k] - theta[k-n]) / (n dt) over the speed window */
void ck_speed_estimate(ck_speed_loop *l, const ck_params *p, int32_t count) {
    l->angle_rad = count * l->rad_per_count;
    if (l->recent_len == l->recent_max) {
        for (int i = 1; i < l->recent_len; i++) l->recent[i - 1] = l->recent[i];
        l->recent_len--;
    }
    l->recent[l->recent_len++] = l->angle_rad;
    if (l->recent_len > 1) {
        l->speed_rad_s = (l->recent[l->recent_len - 1] - l->recent[0]) /
                         ((l->recent_len - 1) * p->loop_period_s);
    }
}

ck_demand ck_speed_control(ck_speed_loop *l, const ck_params *p, double speed_rad_s,
                           double measured_torque_nm) {
    if (!l->has_reference) {
        l->reference_rad = l->angle_rad;
        l->has_reference = true;
    }
    double reference = l->reference_rad + speed_rad_s * p->loop_period_s;
    double window = p->tracking_window_rad;
    reference = ck_py_max(l->angle_rad - window, ck_py_min(l->angle_rad + window, reference));
    l->reference_rad = reference;
    double duty = speed_rad_s / p->no_load_speed_rad_s;
    duty += p->kp_duty_per_rad * (reference - l->angle_rad);
    double limit_duty = l->torque_limit_nm / p->wheel_stall_torque_nm;
    bool limited = false;
    if (fabs(measured_torque_nm) > l->torque_limit_nm && measured_torque_nm * duty > 0.0) {
        duty = copysign(ck_py_min(fabs(duty), limit_duty), duty);
        limited = true;
    }
    return demand(duty, limited);
}
