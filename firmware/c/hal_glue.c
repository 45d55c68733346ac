/* The part of the HAL that is C on the host too: formatting a log line. Every other cb_* call
 * is answered by the simulator (cffi's extern "Python+C" functions of the same module). */
#include <stdarg.h>
#include <stdio.h>

#include "canbench_hal.h"

#define CB_LOG_LINE_MAX 256

void cb_log(const char *format, ...) {
    char line[CB_LOG_LINE_MAX];
    va_list args;
    va_start(args, format);
    vsnprintf(line, sizeof line, format, args);
    va_end(args);
    cb_log_write(line);
}
