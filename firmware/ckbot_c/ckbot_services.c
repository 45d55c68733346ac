/* The module's communication services, written for this firmware (no third-party stack):
 * NMT slave, heartbeat producer, EMCY producer, the command message (RPDO1), the status message
 * (TPDO3 on its event timer, or a remote frame), the SYNC length check and the receive path.
 * Each follows the Python reference (firmware/canopen/: nmt_slave, heartbeat, emcy, pdo,
 * sync_monitor, device) for the parts a CKBot module uses. */
#include <string.h>

#include "ckbot.h"

#define RTR_NOT_SYNC 255u /* TPDO3's transmission type: event-driven */

double ck_now_s(void) { return (double)cb_now_ns() / 1e9; }

/* The rejected-frames count (0x1071): frames refused by rule, and refused commands. */
static void report_rejected(void) {
    cb_stat("rejected_frames", (int64_t)ck.comm.rejected_frames + ck.refused_commands);
}

void ck_reject(void) {
    ck.comm.rejected_frames++;
    report_rejected();
}

void ck_refuse(void) {
    ck.refused_commands++;
    report_rejected();
}

void ck_send(uint32_t id, const uint8_t *data, uint8_t dlc) {
    cb_frame frame = {.id = id, .dlc = dlc, .flags = 0};
    memcpy(frame.data, data, dlc);
    cb_can_send(ck.can, &frame); /* a full TX queue loses the frame, as on the target */
}

/* -- EMCY: one frame per error that appears or goes; the register is the OR of the active ----- */
uint8_t ck_error_register(void) {
    uint8_t bits = 0;
    for (int i = 0; i < ck.comm.emcy.count; i++) bits |= ck.comm.emcy.bits[i];
    return ck.comm.emcy.count ? (uint8_t)(bits | CK_REGISTER_GENERIC) : 0;
}

static void emcy_emit(uint16_t code, uint8_t source, int32_t detail) {
    if (!ck.comm.emcy.enabled) return; /* NMT STOPPED: no EMCY */
    uint16_t ms = (uint16_t)((int64_t)(ck_now_s() * 1000.0) % 0x10000);
    int16_t clamped = (int16_t)(detail > 32767 ? 32767 : detail < -32768 ? -32768 : detail);
    uint8_t payload[8] = {(uint8_t)code, (uint8_t)(code >> 8), ck_error_register(), source,
                          (uint8_t)clamped, (uint8_t)((uint16_t)clamped >> 8), (uint8_t)ms,
                          (uint8_t)(ms >> 8)};
    ck_send(CK_EMCY_BASE + ck.node_id, payload, 8);
}

static int emcy_find(uint16_t code) {
    for (int i = 0; i < ck.comm.emcy.count; i++)
        if (ck.comm.emcy.codes[i] == code) return i;
    return -1;
}

void ck_emcy_signal(uint16_t code, uint8_t bits, uint8_t source, int32_t detail) {
    ck_emcy *e = &ck.comm.emcy;
    if (emcy_find(code) >= 0 || e->count == CK_EMCY_ACTIVE_MAX) return;
    e->codes[e->count] = code;
    e->bits[e->count] = bits;
    e->count++;
    emcy_emit(code, source, detail);
}

void ck_emcy_clear(uint16_t code) {
    ck_emcy *e = &ck.comm.emcy;
    int at = emcy_find(code);
    if (at < 0) return;
    for (int i = at + 1; i < e->count; i++) {
        e->codes[i - 1] = e->codes[i];
        e->bits[i - 1] = e->bits[i];
    }
    e->count--;
    if (e->count == 0) emcy_emit(CK_EMCY_NO_ERROR, 0, 0);
}

/* -- NMT and the heartbeat ----------------------------------------------------------------------- */
static void send_heartbeat(uint8_t state) {
    uint8_t payload[3] = {state, (uint8_t)ck.kind, ck.errors};
    ck_send(CK_HEARTBEAT_BASE + ck.node_id, payload, 3);
}

static void enter_state(uint8_t state) {
    uint8_t previous = ck.comm.nmt_state;
    ck.comm.nmt_state = state;
    if (previous != state) {
        ck.comm.emcy.enabled = state != CK_STOPPED;
        ck_on_nmt_state(state);
    }
}

static void heartbeat_period(uint16_t ms) {
    ck.comm.heartbeat_ms = ms;
    ck.comm.heartbeat_period_s = ms / 1000.0;
    ck.comm.heartbeat_armed = false; /* a new period counts from the next poll */
}

/* Communication parameters to their defaults, the boot-up message, then OPERATIONAL by itself
 * (0x1F80 bit 2, CANopenNode's convention: CKBot modules run from power-on). */
void ck_comm_init(void) {
    static const cb_can_filter none = {0, 0, false};
    cb_can_filter filters[5] = {none, none, none, none, none};
    const uint32_t ids[5] = {CK_NMT_ID, CK_SYNC_ID, CK_SDO_RX_BASE + ck.node_id,
                             CK_COMMAND_BASE + ck.node_id, CK_STATUS_BASE + ck.node_id};
    for (int i = 0; i < 5; i++) {
        filters[i].id = ids[i];
        filters[i].mask = 0x7FF;
    }
    cb_can_set_filters(ck.can, filters, 5);
    heartbeat_period((uint16_t)ck.p.heartbeat_default_ms);
    ck.comm.status_timer_ms = 0;
    ck.comm.status_timer_s = 0.0;
    ck.comm.status_next_s = 0.0;
    ck.comm.error_behaviour = 1;
    ck.comm.rpdo_length_error = 0;
    send_heartbeat(CK_INITIALISING);
    ck.comm.nmt_state = CK_INITIALISING;
    enter_state(CK_PRE_OPERATIONAL);
    enter_state(CK_OPERATIONAL);
}

static void on_nmt(const cb_frame *frame) {
    if (frame->dlc != 2) {
        ck_reject();
        return;
    }
    uint8_t command = frame->data[0], target = frame->data[1];
    if (target != 0 && target != ck.node_id) return; /* another node's: not an error */
    switch (command) {
    case 0x01: enter_state(CK_OPERATIONAL); break;
    case 0x02: enter_state(CK_STOPPED); break;
    case 0x80: enter_state(CK_PRE_OPERATIONAL); break;
    case 0x81:
        enter_state(CK_INITIALISING);
        ck.comm.halted = true;
        cb_reset("NMT reset node");
        break;
    case 0x82:
        enter_state(CK_INITIALISING);
        ck_comm_init();
        ck_on_reset_communication();
        break;
    default: ck_reject();
    }
}

/* -- status (TPDO3): event timer, remote frame ------------------------------------------------ */
static void send_status(void) {
    uint8_t payload[6];
    ck_publish_status(payload);
    ck_send(CK_STATUS_BASE + ck.node_id, payload, 6);
}

static bool status_due(double now_s) {
    ck_comm *c = &ck.comm;
    if (c->status_next_s == 0.0 && c->status_timer_s > 0.0) c->status_next_s = now_s + c->status_timer_s;
    bool expired = c->status_timer_s > 0.0 && now_s >= c->status_next_s;
    if (!expired) return false;
    c->status_next_s += c->status_timer_s; /* keep the cadence; after a gap restart from now */
    if (c->status_next_s <= now_s) c->status_next_s = now_s + c->status_timer_s;
    return true;
}

static void on_remote(const cb_frame *frame) {
    if (frame->id != CK_STATUS_BASE + ck.node_id || ck.comm.nmt_state != CK_OPERATIONAL) {
        ck_reject();
        return;
    }
    send_status();
}

/* -- SYNC: no data expected (no 0x1019); another length is EMCY 0x8240 ------------------------ */
static void on_sync(const cb_frame *frame) {
    if (ck.comm.nmt_state == CK_STOPPED) {
        ck_reject();
        return;
    }
    if (frame->dlc != 0) {
        ck_emcy_signal(CK_EMCY_SYNC_LENGTH, CK_REGISTER_COMMUNICATION, 0, frame->dlc);
        ck_reject();
        return;
    }
    ck_emcy_clear(CK_EMCY_SYNC_LENGTH);
}

/* -- the command message (RPDO1 -> 0x2100) ------------------------------------------------------ */
static void on_command(const cb_frame *frame) {
    ck_comm *c = &ck.comm;
    if (c->nmt_state != CK_OPERATIONAL) {
        ck_reject();
        return;
    }
    uint16_t error = 0;
    if (frame->dlc < CK_COMMAND_DLC) {
        error = CK_EMCY_PDO_TOO_SHORT;
    } else {
        int16_t value = (int16_t)(frame->data[0] | (frame->data[1] << 8));
        bool refused = false;
        ck_on_command(value, &refused);
        if (!refused) c->process_command = value;
        if (frame->dlc > CK_COMMAND_DLC) error = CK_EMCY_PDO_TOO_LONG;
    }
    if (error) ck_reject(); /* a long one is still used from its first bytes */
    if (error != c->rpdo_length_error) {
        uint16_t previous = c->rpdo_length_error;
        c->rpdo_length_error = error;
        if (error) ck_emcy_signal(error, CK_REGISTER_COMMUNICATION, 1, 0);
        if (previous) ck_emcy_clear(previous);
    }
}

static void dispatch(const cb_frame *frame) {
    if (frame->flags & CB_FRAME_EXTENDED) {
        ck_reject();
    } else if (frame->flags & CB_FRAME_REMOTE) {
        on_remote(frame);
    } else if (frame->id == CK_NMT_ID) {
        on_nmt(frame);
    } else if (frame->id == CK_SYNC_ID) {
        on_sync(frame);
    } else if (frame->id == CK_SDO_RX_BASE + ck.node_id) {
        if (ck.comm.nmt_state == CK_STOPPED) ck_reject();
        else ck_sdo_request(frame);
    } else if (frame->id == CK_COMMAND_BASE + ck.node_id) {
        on_command(frame);
    } else {
        ck_reject(); /* passed a stale filter */
    }
}

/* The communication stage of the loop: drain the RX FIFO, heartbeat, status timer. */
void ck_comm_poll(void) {
    cb_frame frame;
    ck_comm *c = &ck.comm;
    while (!c->halted && cb_can_receive(ck.can, &frame) == 1) dispatch(&frame);
    if (c->halted) return;
    double now_s = ck_now_s();
    if (c->heartbeat_period_s > 0.0) {
        if (!c->heartbeat_armed) {
            c->heartbeat_next_s = now_s + c->heartbeat_period_s;
            c->heartbeat_armed = true;
        } else if (now_s >= c->heartbeat_next_s) {
            send_heartbeat(c->nmt_state);
            c->heartbeat_next_s += c->heartbeat_period_s;
            if (c->heartbeat_next_s <= now_s) c->heartbeat_next_s = now_s + c->heartbeat_period_s;
        }
    }
    if (c->nmt_state == CK_OPERATIONAL && status_due(now_s)) send_status();
}

/* What 0x1017 and 0x1802:05 writes do (called by the SDO server after its range checks). */
void ck_set_heartbeat_ms(uint16_t ms) { heartbeat_period(ms); }

void ck_set_status_timer_ms(uint16_t ms) {
    ck.comm.status_timer_ms = ms;
    ck.comm.status_timer_s = ms * 1e-3;
    ck.comm.status_next_s = 0.0;
}
