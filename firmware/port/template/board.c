/* board.c: template of a board port of the pncli reference firmware (docs/firmware.md).
 *
 * Copy this directory to firmware/port/<your-board>/, replace every TODO with your MCU's
 * drivers (vendor HAL, CMSIS, libopencm3, Zephyr, ...), build it with the core
 * (firmware/core/pn_frame.c, pn_fw.c) and verify it with pncli before any valve is
 * connected (docs/firmware.md, "Verify a port").  The template compiles as is (the
 * Cortex-M4 check builds it) but drives nothing: every TODO is a no-op.
 *
 * The rules the core relies on:
 *   - pn_fw_rx_byte() is called for every received byte, in order, from one context;
 *   - pn_fw_host_disconnected() when the host closes the port (USB CDC: DTR drops);
 *   - pn_fw_poll() from the main loop, at least every 100 us, never from an interrupt;
 *   - hal_* are called from pn_fw_poll() only (main-loop context). */
#include <stdint.h>

#include "hal.h"
#include "pn_fw.h"

/* -- the rig: what HELLO_ACK announces (docs/protocol.md sections 5 and 9) ------------------- */
static const pn_fw_config_t rig_config = {
    .period_us = 10000u,                /* 100 Hz, the paper's sample period */
    .schema_hash = PN_SCHEMA_HASH,
    .force_full_scale = 0x7FFFFFFF,     /* TODO: the force ADC's largest |count| */
    .force_zero = 0,                    /* TODO: force count at 0 N (nominal) */
    .pot_lsb_m = 3.66e-6f,              /* TODO: stroke / pot counts of YOUR pots and ADC */
    .pressure_lsb_Pa = 122.0f,          /* TODO: Pa per count of YOUR pressure sensors */
    .force_lsb_N = 0.01f,               /* TODO: N per count of YOUR force sensor */
    .version = PN_PROTOCOL_VERSION,
    .watchdog_ticks = 3u,               /* protocol version 1: do not change */
    .pot_full_scale = 4095u,            /* TODO: 12-bit ADC: 4095 */
    .pressure_full_scale = 4095u,
    .pot_zero = 0u,                     /* TODO: pot count at the retracted stop (nominal) */
    .pressure_zero = 0u,                /* TODO: count at 0 Pa gauge (e.g. 0.5 V offset sensors) */
    .lockstep = 0u,                     /* a board has a clock: real time */
    .reserved = {0, 0, 0},
};

/* -- HAL ---------------------------------------------------------------------------------------- */
void hal_adc_read(uint16_t pot[PN_N_POT], uint16_t pressure[PN_N_PRESSURE], int32_t *force)
{
    /* TODO: the 13 conversions of this tick.  Best: a timer-triggered scan with DMA started
     * ~100 us before the tick, collected here; reading 13 channels on a 12-bit SAR ADC
     * directly also fits (13 x ~2 us).  Median-of-3 or oversampling is fine if it ends
     * within the budget (docs/firmware.md, "Timing budget"). */
    for (unsigned i = 0; i < PN_N_POT; i++)
        pot[i] = 0;
    for (unsigned i = 0; i < PN_N_PRESSURE; i++)
        pressure[i] = 0;
    *force = 0;
}

void hal_pwm_set(const uint16_t duty[PN_N_VALVES])
{
    /* TODO: compare = duty * timer_period / 10000 on the six valve channels (preload
     * enabled, so the new duty starts at the next PWM period).  The valve PWM carrier is
     * the rig's (e.g. 100 Hz = the sample period, on-time duty/10000 * period). */
    (void)duty;
}

void hal_vent(void)
{
    /* TODO: force every valve output low (coil off = chamber vented): set the compares to 0
     * AND, if the timer may be stopped or broken, drive the pins low as GPIO.  This is the
     * safe state: make it independent of the PWM timer if you can (e.g. an enable pin). */
}

uint32_t hal_micros(void)
{
    /* TODO: a free-running 32-bit timer at 1 MHz (e.g. TIM2 with prescaler SystemCoreClock/1e6),
     * or DWT->CYCCNT / (SystemCoreClock / 1000000) if it cannot wrap between two polls. */
    return 0u;
}

void hal_write(const uint8_t *data, uint16_t n)
{
    /* TODO: queue the frame for the host (USB CDC: the IN endpoint's FIFO; UART: a TX ring
     * drained by DMA or the TXE interrupt).  If it does not fit, drop the whole frame. */
    (void)data;
    (void)n;
}

/* -- interrupts: the byte-received callback ----------------------------------------------------- */
void board_uart_rx_isr(uint8_t byte)   /* TODO: call from your UART RXNE / USB CDC OUT handler */
{
    pn_fw_rx_byte(byte);
}

void board_cdc_line_state(int dtr)     /* TODO: call from USB CDC SET_CONTROL_LINE_STATE */
{
    if (!dtr)
        pn_fw_host_disconnected();
}

/* -- boot ------------------------------------------------------------------------------------------ */
static uint32_t board_random32(void)
{
    /* TODO: a number that differs at every boot: the RNG peripheral, or the unique device ID
     * mixed with ADC noise and a counter kept in backup RAM.  The host uses it to tell a
     * reboot from a reconnection (docs/protocol.md section 8). */
    return 0x12345678u;
}

int main(void)
{
    /* TODO: clocks, GPIO with every valve pin LOW first, the PWM timer, the ADC, the 1 MHz
     * timer, the UART / USB; an independent watchdog (IWDG, ~50 ms) refreshed in this loop
     * resets a hung MCU, and a reset boots vented. */
    hal_vent();
    pn_fw_init(&rig_config, board_random32());
    for (;;) {
        pn_fw_poll();
        /* TODO: refresh the independent watchdog here */
    }
}
