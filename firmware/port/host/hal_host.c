/* hal_host.c: the "board" of the firmware in the loop: the HAL on a host computer, fed by
 * Python (pncli/emulator/firmware.py, through ctypes) with the simulator's ADC readings,
 * a clock, the host's bytes; it keeps the PWM duties and the bytes written for Python to
 * take.  Not part of a real port (it uses no hardware and keeps everything in RAM). */
#include <stdint.h>
#include <string.h>

#include "hal.h"
#include "pn_fw.h"

#define TX_CAP 16384u

static uint16_t adc_pot[PN_N_POT], adc_pressure[PN_N_PRESSURE];
static int32_t adc_force;
static uint16_t pwm[PN_N_VALVES];
static uint32_t now_us;
static uint8_t tx[TX_CAP];
static uint32_t tx_len;
static uint32_t counts[4]; /* adc reads, pwm sets, vents, tx frames dropped */

void hal_adc_read(uint16_t pot[PN_N_POT], uint16_t pressure[PN_N_PRESSURE], int32_t *force)
{
    memcpy(pot, adc_pot, sizeof adc_pot);
    memcpy(pressure, adc_pressure, sizeof adc_pressure);
    *force = adc_force;
    counts[0]++;
}

void hal_pwm_set(const uint16_t duty[PN_N_VALVES])
{
    memcpy(pwm, duty, sizeof pwm);
    counts[1]++;
}

void hal_vent(void)
{
    memset(pwm, 0, sizeof pwm);
    counts[2]++;
}

uint32_t hal_micros(void)
{
    return now_us;
}

void hal_write(const uint8_t *data, uint16_t n)
{
    if (tx_len + n > TX_CAP) {   /* a whole frame or nothing */
        counts[3]++;
        return;
    }
    memcpy(tx + tx_len, data, n);
    tx_len += n;
}

/* -- the Python side ------------------------------------------------------------------------ */
void host_set_adc(const uint16_t *pot, const uint16_t *pressure, int32_t force)
{
    memcpy(adc_pot, pot, sizeof adc_pot);
    memcpy(adc_pressure, pressure, sizeof adc_pressure);
    adc_force = force;
}

void host_set_time_us(uint32_t t)
{
    now_us = t;
}

void host_get_pwm(uint16_t *out)
{
    memcpy(out, pwm, sizeof pwm);
}

void host_get_counts(uint32_t *out)
{
    memcpy(out, counts, sizeof counts);
}

uint32_t host_take_tx(uint8_t *out, uint32_t cap)
{
    uint32_t n = tx_len < cap ? tx_len : cap;
    memcpy(out, tx, n);
    memmove(tx, tx + n, tx_len - n);
    tx_len -= n;
    return n;
}

void host_rx(const uint8_t *data, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; i++)
        pn_fw_rx_byte(data[i]);
}

uint32_t host_info_size(void)
{
    return (uint32_t)sizeof(pn_fw_info_t);
}

uint32_t host_config_size(void)
{
    return (uint32_t)sizeof(pn_fw_config_t);
}
