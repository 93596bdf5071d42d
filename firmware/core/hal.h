/* hal.h: the board interface of the pncli reference firmware (docs/firmware.md, "HAL").
 *
 * The core (pn_fw.c) calls the six functions below and nothing else of the board; the
 * board calls into the core through pn_fw.h: pn_fw_rx_byte() for every byte received from
 * the host (the byte-received callback, usually from the UART / USB interrupt),
 * pn_fw_host_disconnected() when it can tell the host closed the port (USB CDC: DTR
 * dropped), and pn_fw_poll() from its main loop.  All calls of the core into the HAL are
 * made from the main loop (pn_fw_poll), never from an interrupt. */
#ifndef PN_HAL_H
#define PN_HAL_H

#include <stdint.h>

#define PN_N_VALVES 6u
#define PN_N_POT 6u
#define PN_N_PRESSURE 6u

/* Read every channel now (called once per tick, right after the valves are latched):
 * six potentiometer counts (links a..f), six pressure counts (chambers a..f) and the
 * force-sensor count.  Counts are raw ADC codes; a reading at 0 or at the full scale of
 * pn_fw_config_t is reported as SATURATED.  Budget: <= 1 ms (start the conversions with
 * a timer and only collect them here if the ADC is slow). */
void hal_adc_read(uint16_t pot[PN_N_POT], uint16_t pressure[PN_N_PRESSURE], int32_t *force);

/* Drive the six valves: duty[i] in 0..PN_DUTY_FULL_SCALE (10000 = always on), PWM on-time
 * duty/10000 * period.  Takes effect at once (update the compare registers; a glitch-free
 * update at the next PWM period is fine).  Never called with a duty above 10000. */
void hal_pwm_set(const uint16_t duty[PN_N_VALVES]);

/* Every coil off = every chamber vented (the safe state).  Called at boot, on DISARM, on a
 * watchdog trip and when the host leaves.  Must not fail and must not wait. */
void hal_vent(void);

/* A free-running microsecond clock, wrapping at 2^32 (71.6 min).  Monotonic; resolution
 * 1 us or better; read from the main loop only. */
uint32_t hal_micros(void);

/* Queue n bytes (one whole frame, n <= 59) for the host.  Must not block for long: copy
 * into a TX buffer or start a DMA and return.  If the buffer is full, drop the whole frame
 * (the host counts a lost frame), never a part of it. */
void hal_write(const uint8_t *data, uint16_t n);

#endif /* PN_HAL_H */
