/* ems_platform.c - the platform part of the embedded NMPC: a POSIX monotonic clock for the
 * timing hook (ems_set_clock). The core (riccati.c, qp.c, rti.c) makes no system call; a
 * target without POSIX gives its own clock, or none. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 199309L /* clock_gettime in strict C99 */
#endif
#include <time.h>

#include "energympc_nmpc.h"

double ems_clock_monotonic_ms(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e3 * (double)ts.tv_sec + 1e-6 * (double)ts.tv_nsec;
}
