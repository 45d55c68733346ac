/* Expedited SDO (CiA 301 7.2.4.3.3/6) of the module's object dictionary.
 *
 * The objects are those of ckbot_module.eds that fit one expedited frame: each has a size,
 * signedness, access, the EDS's limits, and a read and a write function for what the Python
 * reference's hooks do. Segmented and block transfers are not served: their initiate frames
 * are answered with abort 0x05040001 (the reference serves them); the EDS's long strings
 * (0x1008, 0x1009, 0x100A) and 0x2102 are therefore not in this table. */
#include <math.h>
#include <string.h>

#include "ckbot.h"

#define CCS_DOWNLOAD 1
#define CCS_UPLOAD 2
#define CCS_ABORT 4
#define SCS_UPLOAD_EXPEDITED 0x43
#define SCS_DOWNLOAD 0x60
#define SCS_ABORT 0x80
#define FLAG_EXPEDITED 0x02
#define FLAG_SIZE 0x01

typedef struct {
    uint16_t index;
    uint8_t sub;
    uint8_t size;    /* bytes on the wire */
    bool is_signed;
    bool writable;
    int64_t low, high;
} od_entry;

#define U8 1, false
#define U16 2, false
#define U32 4, false
#define I16 2, true
#define RO false, 0, 0
static const od_entry OD[] = {
    {0x1000, 0, 4, false, RO},  /* module type string */
    {0x1001, 0, U8, RO},
    {0x1017, 0, U16, true, 0, 60000},
    {0x1018, 0, U8, RO},
    {0x1018, 1, U32, RO},
    {0x1018, 2, U32, RO},
    {0x1018, 3, U32, RO},
    {0x1018, 4, U32, RO},
    {0x1029, 0, U8, RO},
    {0x1029, 1, U8, true, 0, 2},
    {0x1050, 0, I16, true, -9000, 9001},
    {0x1051, 0, I16, RO},
    {0x1052, 0, I16, RO},
    {0x1053, 0, I16, RO},
    {0x1054, 0, U16, true, 1, 1500},
    {0x1055, 0, I16, true, -9000, 9000},
    {0x1056, 0, I16, true, -9000, 9000},
    {0x1057, 0, U16, true, 0, 20000},
    {0x1058, 0, U16, true, 0, 2000},
    {0x1060, 0, U8, true, 0, 2},
    {0x1061, 0, I16, true, -9000, 9000},
    {0x1062, 0, I16, RO},
    {0x1070, 0, U8, true, 0, 0},
    {0x1071, 0, U32, RO},
    {0x1802, 0, U8, RO},
    {0x1802, 5, U16, true, 0, 60000},
    {0x2100, 0, I16, true, -32768, 32767},
    {0x2101, 0, I16, RO},
};
#define OD_ENTRIES (sizeof OD / sizeof OD[0])

static uint32_t find(uint16_t index, uint8_t sub, const od_entry **found) {
    bool index_known = false;
    for (size_t i = 0; i < OD_ENTRIES; i++) {
        if (OD[i].index != index) continue;
        index_known = true;
        if (OD[i].sub == sub) {
            *found = &OD[i];
            return 0;
        }
    }
    return index_known ? CK_ABORT_NO_SUB_INDEX : CK_ABORT_NO_OBJECT;
}

static void respond(const uint8_t payload[8]) { ck_send(CK_SDO_TX_BASE + ck.node_id, payload, 8); }

static void abort_transfer(const uint8_t *request, uint32_t code) {
    uint8_t payload[8] = {SCS_ABORT, request[1], request[2], request[3], (uint8_t)code,
                          (uint8_t)(code >> 8), (uint8_t)(code >> 16), (uint8_t)(code >> 24)};
    ck_reject(); /* a request answered with an abort was refused */
    respond(payload);
}

static uint32_t upload(const uint8_t *request, uint8_t response[8]) {
    uint16_t index = (uint16_t)(request[1] | (request[2] << 8));
    const od_entry *entry = NULL;
    uint32_t code = find(index, request[3], &entry);
    if (code) return code;
    int64_t value = 0;
    uint8_t text[4] = {0};
    code = ck_read_object(index, request[3], &value, text);
    if (code) return code;
    response[0] = (uint8_t)(SCS_UPLOAD_EXPEDITED | ((4 - entry->size) << 2));
    memcpy(response + 1, request + 1, 3);
    if (index == 0x1000) {
        memcpy(response + 4, text, 4);
    } else {
        uint64_t bits = (uint64_t)value;
        for (int i = 0; i < entry->size; i++) response[4 + i] = (uint8_t)(bits >> (8 * i));
    }
    return 0;
}

static int64_t decode(const od_entry *entry, const uint8_t *data) {
    uint64_t bits = 0;
    for (int i = 0; i < entry->size; i++) bits |= (uint64_t)data[i] << (8 * i);
    if (entry->is_signed && (bits >> (8 * entry->size - 1)) & 1) {
        return (int64_t)bits - ((int64_t)1 << (8 * entry->size));
    }
    return (int64_t)bits;
}

static uint32_t download(const uint8_t *request, uint8_t response[8]) {
    uint16_t index = (uint16_t)(request[1] | (request[2] << 8));
    const od_entry *entry = NULL;
    uint32_t code = find(index, request[3], &entry);
    if (code) return code;
    if (!entry->writable) return CK_ABORT_WRITE_TO_READ_ONLY;
    if (!(request[0] & FLAG_EXPEDITED)) return CK_ABORT_COMMAND_SPECIFIER; /* segmented */
    int size = (request[0] & FLAG_SIZE) ? 4 - ((request[0] >> 2) & 0x3) : entry->size;
    if (size != entry->size) return CK_ABORT_LENGTH_MISMATCH;
    int64_t value = decode(entry, request + 4);
    if (value < entry->low || value > entry->high) {
        return value > entry->high ? CK_ABORT_VALUE_TOO_HIGH : CK_ABORT_VALUE_TOO_LOW;
    }
    code = ck_write_object(index, request[3], value);
    if (code) return code;
    memset(response, 0, 8);
    response[0] = SCS_DOWNLOAD;
    memcpy(response + 1, request + 1, 3);
    return 0;
}

void ck_sdo_request(const cb_frame *frame) {
    uint8_t request[8] = {0};
    uint8_t response[8] = {0};
    memcpy(request, frame->data, frame->dlc);
    if (frame->dlc != 8) {
        abort_transfer(request, CK_ABORT_COMMAND_SPECIFIER);
        return;
    }
    int ccs = request[0] >> 5;
    uint32_t code = CK_ABORT_COMMAND_SPECIFIER; /* segments, block transfers: not served */
    if (ccs == CCS_ABORT) return;
    if (ccs == CCS_UPLOAD) code = upload(request, response);
    if (ccs == CCS_DOWNLOAD) code = download(request, response);
    if (code) abort_transfer(request, code);
    else respond(response);
}
