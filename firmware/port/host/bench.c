/* bench.c: host-measured time of the firmware's work per tick (pncli.emulator.firmware_build.
 * measure_tick_time).  A busy link: every tick the host's COMMAND arrives byte by byte
 * through pn_fw_rx_byte(), then pn_fw_process_rx() and pn_fw_run_tick() run; every 50th
 * tick a HELLO and an ARM come too (the longest replies).  Prints ticks, mean, p99, max of the
 * thread's CPU time per tick. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "hal.h"
#include "pn_frame.h"
#include "pn_fw.h"

static uint32_t now_us, sink;
static uint16_t pwm[PN_N_VALVES];

void hal_adc_read(uint16_t pot[PN_N_POT], uint16_t pressure[PN_N_PRESSURE], int32_t *force)
{
    for (unsigned i = 0; i < 6; i++) {
        pot[i] = (uint16_t)(256u + 100u * i + (now_us & 7u));
        pressure[i] = (uint16_t)(1024u + 200u * i);
    }
    *force = -125;
}
void hal_pwm_set(const uint16_t duty[PN_N_VALVES]) { memcpy(pwm, duty, sizeof pwm); }
void hal_vent(void) { memset(pwm, 0, sizeof pwm); }
uint32_t hal_micros(void) { return now_us; }
void hal_write(const uint8_t *data, uint16_t n) { for (uint16_t i = 0; i < n; i++) sink += data[i]; }

/* the thread's CPU time: the work of the tick, without the time the OS gave to other processes
 * (a shared host preempts a loop for milliseconds; a microcontroller does not) */
static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int cmp(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void feed(const uint8_t *p, uint16_t n)
{
    for (uint16_t i = 0; i < n; i++)
        pn_fw_rx_byte(p[i]);
}

static uint16_t frame_of(uint8_t *buf, uint8_t type, uint32_t seq, const uint16_t *duties)
{
    uint8_t p[PN_MAX_PAYLOAD];
    uint8_t n = pn_payload_size(type);
    if (type == PN_MSG_COMMAND) {
        pn_command_t c;
        c.seq = seq;
        memcpy(c.duties, duties, sizeof c.duties);
        pn_command_pack(&c, p);
    } else if (type == PN_MSG_HELLO) {
        pn_hello_t h = {seq, PN_PROTOCOL_VERSION, PN_SCHEMA_HASH};
        pn_hello_pack(&h, p);
    } else {
        p[0] = type;
        pn_put_u32(p + 1, seq);
    }
    return pn_frame_encode(p, n, buf);
}

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 100000;
    double *dt = malloc(sizeof(double) * (size_t)n), sum = 0.0;
    double *heavy = malloc(sizeof(double) * (size_t)(n / 50 + 1));
    long nh = 0;
    pn_fw_config_t cfg = {10000u, PN_SCHEMA_HASH, 0x7FFFFFFF, 0, 3.66e-6f, 122.0f, 0.01f,
                          PN_PROTOCOL_VERSION, 3, 0xFFFF, 0xFFFF, 256, 1024, 0, {0, 0, 0}};
    uint8_t f[PN_FRAME_MAX], g[PN_FRAME_MAX];
    uint16_t duties[6] = {0, 2500, 5000, 7500, 10000, 1234};
    uint16_t nf, ng;
    if (!dt || !heavy)
        return 1;
    pn_fw_init(&cfg, 0x12345678u);
    pn_fw_run_tick();                                       /* tick 0 */
    ng = frame_of(g, PN_MSG_HELLO, 1, duties);
    feed(g, ng);
    ng = frame_of(g, PN_MSG_ARM, 2, duties);
    feed(g, ng);
    pn_fw_process_rx();
    for (long k = 0; k < n; k++) {
        double t0, t1;
        duties[k % 6] = (uint16_t)((k * 37) % 10001);
        nf = frame_of(f, PN_MSG_COMMAND, (uint32_t)k, duties);   /* answers SAMPLE k */
        now_us += cfg.period_us;
        t0 = now_s();
        feed(f, nf);
        if (k % 50 == 0) {
            ng = frame_of(g, PN_MSG_HELLO, (uint32_t)k, duties);
            feed(g, ng);
            ng = frame_of(g, PN_MSG_ARM, (uint32_t)k, duties);
            feed(g, ng);
        }
        pn_fw_process_rx();
        pn_fw_run_tick();
        t1 = now_s();
        dt[k] = (t1 - t0) * 1e6;
        sum += dt[k];
        if (k % 50 == 0)
            heavy[nh++] = dt[k];
    }
    {
        pn_fw_info_t info;
        pn_fw_get_info(&info);
        if (info.state != PN_STATE_ARMED || info.commands_ok != (uint32_t)n || info.rx_corrupt != 0) {
            fprintf(stderr, "bench: device not driven as expected (state %u, ok %u, corrupt %u)\n",
                    (unsigned)info.state, (unsigned)info.commands_ok, (unsigned)info.rx_corrupt);
            return 2;
        }
    }
    qsort(dt, (size_t)n, sizeof(double), cmp);
    qsort(heavy, (size_t)nh, sizeof(double), cmp);
    /* heavy_median: the costliest path (COMMAND + HELLO + ARM + tick), free of the host's noise */
    printf("ticks=%ld mean_us=%.3f p99_us=%.3f max_us=%.3f heavy_median_us=%.3f sink=%u\n", n,
           sum / (double)n, dt[(size_t)((double)n * 0.99)], dt[n - 1], heavy[nh / 2], (unsigned)(sink & 1u));
    free(dt);
    free(heavy);
    return 0;
}
