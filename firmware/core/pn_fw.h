/* pn_fw.h: the device side of the pncli rig protocol (docs/protocol.md), board independent.
 *
 * A port calls pn_fw_init() once at boot, pn_fw_rx_byte() for every byte from the host
 * (interrupt context is fine), pn_fw_host_disconnected() when the host closes the port
 * (interrupt context is fine) and pn_fw_poll() from its main loop, as often as it can
 * (at least every 100 us; more often lowers the command latency).  The core has no
 * dynamic memory and uses nothing of libc but <stdint.h> and <string.h>. */
#ifndef PN_FW_H
#define PN_FW_H

#include <stdint.h>

#include "pn_messages.h"

/* What the device announces in HELLO_ACK and how it ticks.  Plain fields, no padding
 * surprises: 4-byte fields first, then 2-byte, then 1-byte (the host binding mirrors it). */
typedef struct {
    uint32_t period_us;          /* tick period (10000 for the paper's rig) */
    uint32_t schema_hash;        /* PN_SCHEMA_HASH (a test may announce another) */
    int32_t force_full_scale;    /* largest |force count| */
    int32_t force_zero;          /* nominal force count at 0 N */
    float pot_lsb_m;             /* nominal pot gain, m per count */
    float pressure_lsb_Pa;       /* nominal pressure gain, Pa per count (gauge) */
    float force_lsb_N;           /* nominal force gain, N per count */
    uint16_t version;            /* PN_PROTOCOL_VERSION */
    uint16_t watchdog_ticks;     /* 3 in protocol version 1 */
    uint16_t pot_full_scale;     /* largest pot count */
    uint16_t pressure_full_scale;
    uint16_t pot_zero;           /* nominal pot count at 0 m */
    uint16_t pressure_zero;      /* nominal pressure count at 0 Pa gauge */
    uint8_t lockstep;            /* 1: no clock, one tick per COMMAND (section 7.4; host-in-the-loop only) */
    uint8_t reserved[3];
} pn_fw_config_t;

/* A snapshot of the device for tests and diagnostics (all 32-bit: a stable layout). */
typedef struct {
    uint32_t k;                  /* tick of the current boot (valid if started) */
    uint32_t started;            /* 1 once tick 0 has run */
    uint32_t state;              /* PN_STATE_* */
    uint32_t latched;            /* latched fault bits (WATCHDOG) */
    uint32_t handshake_ok;       /* a matching HELLO since boot / since the host left */
    uint32_t applied_seq;        /* seq of the command driving the valves (PN_NO_SEQ: none) */
    uint32_t has_pending;        /* a valid COMMAND waits for the next tick */
    uint32_t pending_seq;
    uint32_t tick_due;           /* a tick is due now */
    uint32_t next_due_us;        /* real time: when the next tick is due (hal_micros time) */
    uint32_t boot_id;
    uint32_t commands_ok, commands_rejected, commands_ignored;
    uint32_t rx_corrupt;         /* corrupt frames since boot (STATUS rx_corrupt) */
    uint32_t rx_overflow;        /* bytes lost because the receive ring was full */
    uint32_t watchdog_trips, ticks, samples_resent, host_disconnects, overruns;
    uint32_t max_late_us;        /* real time: the latest a tick started after its due time */
} pn_fw_info_t;

void pn_fw_init(const pn_fw_config_t *cfg, uint32_t boot_id);  /* boot: DISARMED, vented, tick 0 due */
void pn_fw_rx_byte(uint8_t byte);          /* byte-received callback (ISR-safe, never blocks) */
void pn_fw_host_disconnected(void);        /* the host closed the port (ISR-safe) */
void pn_fw_poll(void);                     /* main loop: pn_fw_process_rx(), then every due tick */

/* The parts of pn_fw_poll(), for a host harness that must act between them (firmware in the loop). */
void pn_fw_process_rx(void);               /* handle the bytes received (stops once a lock-step tick is due) */
int pn_fw_tick_due(void);                  /* a tick is due now (real time: hal_micros() reached it) */
void pn_fw_run_tick(void);                 /* latch, watchdog, sample, SAMPLE out (section 7.1) */
void pn_fw_get_info(pn_fw_info_t *out);

#endif /* PN_FW_H */
