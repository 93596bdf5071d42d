/* pn_fw.c: the device state machine of docs/protocol.md: handshake, ARM / DISARM, SAFE,
 * watchdog, real-time and lock-step ticks, the duty latch and the SAMPLE assembly. */
#include "pn_fw.h"

#include <string.h>

#include "hal.h"
#include "pn_frame.h"

#define RX_RING_SIZE 512u      /* power of two: > 5 ticks of host traffic at 1 Mbaud */
#define RX_RING_MASK (RX_RING_SIZE - 1u)

/* receive ring: written by pn_fw_rx_byte (interrupt), read by pn_fw_process_rx (main loop) */
static volatile uint8_t rx_ring[RX_RING_SIZE];
static volatile uint16_t rx_head;         /* written by the ISR only */
static volatile uint16_t rx_tail;         /* written by the main loop only */
static volatile uint32_t rx_overflow;
static volatile uint8_t host_gone;

static struct {
    pn_fw_config_t cfg;
    uint32_t boot_id;
    uint32_t k;
    uint8_t started;
    uint8_t state;
    uint8_t handshake_ok;
    uint8_t lockstep_due;
    uint16_t latched;          /* WATCHDOG until DISARM */
    uint16_t transient;        /* RX_CORRUPT, BAD_COMMAND, OVERRUN: cleared once reported */
    uint16_t duties[PN_N_VALVES];
    uint32_t applied_seq;
    uint8_t has_pending, has_newest;
    uint16_t pending_duties[PN_N_VALVES];
    uint32_t pending_seq, newest_seq;
    uint16_t missed;
    uint32_t next_due_us;
    uint32_t max_late_us;
    pn_deframer_t rx;
    uint8_t last_sample[PN_FRAME_MAX];  /* the current SAMPLE frame (lock-step retransmission) */
    uint16_t last_sample_len;
    uint32_t commands_ok, commands_rejected, commands_ignored, rx_corrupt;
    uint32_t watchdog_trips, ticks, samples_resent, host_disconnects, overruns;
} fw;

static void send_payload(const uint8_t *p, uint8_t n)
{
    uint8_t frame[PN_FRAME_MAX];
    hal_write(frame, pn_frame_encode(p, n, frame));
}

static void vent(void)
{
    memset(fw.duties, 0, sizeof fw.duties);
    hal_vent();
}

void pn_fw_init(const pn_fw_config_t *cfg, uint32_t boot_id)
{
    uint16_t head = rx_head;
    memset(&fw, 0, sizeof fw);
    fw.cfg = *cfg;
    fw.boot_id = boot_id;
    fw.state = PN_STATE_DISARMED;
    fw.applied_seq = PN_NO_SEQ;
    pn_deframer_reset(&fw.rx);
    rx_tail = head;                /* bytes before the boot are gone */
    rx_overflow = 0;
    host_gone = 0;
    vent();
    fw.lockstep_due = 1;           /* SAMPLE 0 at boot */
    fw.next_due_us = hal_micros(); /* real time: tick 0 now */
}

void pn_fw_rx_byte(uint8_t byte)
{
    uint16_t h = rx_head;
    if ((uint16_t)(h - rx_tail) >= RX_RING_SIZE) {
        rx_overflow++;
        return;
    }
    rx_ring[h & RX_RING_MASK] = byte;
    rx_head = (uint16_t)(h + 1u);
}

void pn_fw_host_disconnected(void)
{
    host_gone = 1;
}

/* -- replies -------------------------------------------------------------------------------- */
static void send_status(uint8_t request_type, uint32_t seq, uint8_t code)
{
    uint8_t p[PN_SIZE_STATUS];
    pn_status_t s;
    s.seq = seq;
    s.request_type = request_type;
    s.code = code;
    s.state = fw.state;
    s.faults = fw.latched;
    s.rx_corrupt = fw.rx_corrupt;
    pn_status_pack(&s, p);
    send_payload(p, PN_SIZE_STATUS);
}

static void send_hello_ack(uint32_t seq)
{
    uint8_t p[PN_SIZE_HELLO_ACK];
    pn_hello_ack_t a;
    const pn_fw_config_t *c = &fw.cfg;
    a.seq = seq;
    a.version = c->version;
    a.schema_hash = c->schema_hash;
    a.period_us = c->period_us;
    a.watchdog_ticks = c->watchdog_ticks;
    a.flags = c->lockstep ? PN_HELLO_ACK_FLAG_LOCKSTEP : 0u;
    a.state = fw.state;
    a.boot_id = fw.boot_id;
    a.n_pot = PN_N_POT;
    a.n_pressure = PN_N_PRESSURE;
    a.n_force = 1;
    a.pot_full_scale = c->pot_full_scale;
    a.pressure_full_scale = c->pressure_full_scale;
    a.force_full_scale = c->force_full_scale;
    a.pot_zero = c->pot_zero;
    a.pot_lsb_m = c->pot_lsb_m;
    a.pressure_zero = c->pressure_zero;
    a.pressure_lsb_Pa = c->pressure_lsb_Pa;
    a.force_zero = c->force_zero;
    a.force_lsb_N = c->force_lsb_N;
    pn_hello_ack_pack(&a, p);
    send_payload(p, PN_SIZE_HELLO_ACK);
}

static void resend_sample(void)
{
    if (fw.last_sample_len)
        hal_write(fw.last_sample, fw.last_sample_len);
}

/* -- host messages --------------------------------------------------------------------------- */
static void disarm(void)
{
    fw.state = PN_STATE_DISARMED;
    vent();
    fw.has_pending = 0;
    fw.latched = 0;
}

static void on_command(const uint8_t *p)
{
    pn_command_t c;
    unsigned i;
    int ok;
    pn_command_unpack(p, &c);
    if (fw.state != PN_STATE_ARMED) {
        fw.commands_ignored++;             /* a calibrating host sends zeros: no flag */
    } else {
        ok = fw.started && c.seq <= fw.k && !(fw.has_newest && c.seq < fw.newest_seq);
        for (i = 0; i < PN_N_VALVES; i++)
            if (c.duties[i] > PN_DUTY_FULL_SCALE)
                ok = 0;
        if (!ok) {
            fw.commands_rejected++;
            fw.transient |= PN_FAULT_BAD_COMMAND;
        } else {
            memcpy(fw.pending_duties, c.duties, sizeof fw.pending_duties);
            fw.pending_seq = c.seq;
            fw.has_pending = 1;
            fw.newest_seq = c.seq;
            fw.has_newest = 1;
            fw.commands_ok++;
        }
    }
    if (fw.cfg.lockstep && fw.started) {
        if (c.seq == fw.k) {
            fw.lockstep_due = 1;           /* the answer to SAMPLE k clocks tick k+1 */
        } else if (fw.k > 0 && c.seq == fw.k - 1u) {
            resend_sample();               /* the host missed SAMPLE k (section 7.4) */
            fw.samples_resent++;
        }
    }
}

static void on_payload(const uint8_t *p)
{
    uint8_t type = p[0];
    uint32_t seq = pn_get_u32(p + 1);
    switch (type) {
    case PN_MSG_COMMAND:
        on_command(p);
        break;
    case PN_MSG_HELLO: {
        pn_hello_t h;
        pn_hello_unpack(p, &h);
        fw.handshake_ok = (h.version == fw.cfg.version && h.schema_hash == fw.cfg.schema_hash);
        send_hello_ack(seq);
        if (fw.cfg.lockstep)
            resend_sample();
        break;
    }
    case PN_MSG_ARM:
        if (!fw.handshake_ok) {
            send_status(type, seq, PN_STATUS_NO_HANDSHAKE);
        } else if (fw.state == PN_STATE_SAFE) {
            send_status(type, seq, PN_STATUS_BAD_STATE);
        } else {
            if (fw.state == PN_STATE_DISARMED) {   /* ARM while ARMED changes nothing */
                fw.state = PN_STATE_ARMED;
                fw.applied_seq = PN_NO_SEQ;
                fw.has_pending = 0;
                fw.has_newest = 0;
                fw.missed = 0;
            }
            send_status(type, seq, PN_STATUS_OK);
        }
        break;
    case PN_MSG_DISARM:
        disarm();
        send_status(type, seq, PN_STATUS_OK);
        break;
    default:                                       /* a device -> host type sent to the device */
        send_status(type, seq, PN_STATUS_UNEXPECTED);
        break;
    }
}

static void on_frame(int r)
{
    const pn_deframer_t *d = &fw.rx;
    if (r == PN_RX_OK) {
        on_payload(d->payload);
        return;
    }
    if (r == PN_RX_BAD_LENGTH && d->payload_len >= PN_SIZE_HELLO && d->payload[0] == PN_MSG_HELLO) {
        /* a host of another protocol version: answer, so it can name both; no ARM */
        fw.handshake_ok = 0;
        send_hello_ack(pn_get_u32(d->payload + 1));
        return;
    }
    fw.rx_corrupt++;
    fw.transient |= PN_FAULT_RX_CORRUPT;
}

void pn_fw_process_rx(void)
{
    if (host_gone) {
        host_gone = 0;
        pn_deframer_reset(&fw.rx);                 /* a partial frame of the old host */
        disarm();
        fw.handshake_ok = 0;
        fw.host_disconnects++;
    }
    while (rx_tail != rx_head) {
        uint8_t b;
        int r;
        if (fw.cfg.lockstep && fw.lockstep_due)
            return;                                /* run the tick before the next frame */
        b = rx_ring[rx_tail & RX_RING_MASK];
        rx_tail = (uint16_t)(rx_tail + 1u);
        r = pn_deframer_push(&fw.rx, b);
        if (r != PN_RX_NONE)
            on_frame(r);
    }
}

/* -- the clock --------------------------------------------------------------------------------- */
int pn_fw_tick_due(void)
{
    if (fw.cfg.lockstep)
        return fw.lockstep_due;
    return (int32_t)(hal_micros() - fw.next_due_us) >= 0;
}

static uint16_t sample_flags(const pn_sample_t *s)
{
    const pn_fw_config_t *c = &fw.cfg;
    unsigned i;
    for (i = 0; i < PN_N_POT; i++)
        if (s->pot[i] == 0 || s->pot[i] >= c->pot_full_scale)
            return PN_FAULT_SATURATED;
    for (i = 0; i < PN_N_PRESSURE; i++)
        if (s->pressure[i] == 0 || s->pressure[i] >= c->pressure_full_scale)
            return PN_FAULT_SATURATED;
    if (s->force >= c->force_full_scale || s->force <= -c->force_full_scale)
        return PN_FAULT_SATURATED;
    return 0;
}

void pn_fw_run_tick(void)
{
    uint8_t p[PN_SIZE_SAMPLE];
    pn_sample_t s;
    if (fw.cfg.lockstep) {
        fw.lockstep_due = 0;
    } else {
        uint32_t late = hal_micros() - fw.next_due_us;
        if ((int32_t)late > 0 && late > fw.max_late_us)
            fw.max_late_us = late;
        if ((int32_t)late > (int32_t)fw.cfg.period_us) {   /* more than a period late */
            fw.transient |= PN_FAULT_OVERRUN;
            fw.overruns++;
        }
        fw.next_due_us += fw.cfg.period_us;                 /* no tick is skipped */
    }
    fw.k = fw.started ? fw.k + 1u : 0u;
    fw.started = 1;
    fw.ticks++;
    /* 1. latch the newest valid COMMAND, or count a watchdog miss */
    if (fw.state == PN_STATE_ARMED) {
        if (fw.has_pending) {
            memcpy(fw.duties, fw.pending_duties, sizeof fw.duties);
            hal_pwm_set(fw.duties);
            fw.applied_seq = fw.pending_seq;
            fw.has_pending = 0;
            fw.missed = 0;
        } else if (++fw.missed >= fw.cfg.watchdog_ticks) {
            uint8_t f[PN_SIZE_FAULT];
            pn_fault_t m;
            fw.state = PN_STATE_SAFE;
            vent();
            fw.latched |= PN_FAULT_WATCHDOG;
            fw.watchdog_trips++;
            m.seq = fw.k;
            m.faults = fw.latched;
            m.state = fw.state;
            m.cause = 0;                                    /* bit number of WATCHDOG */
            pn_fault_pack(&m, f);
            send_payload(f, PN_SIZE_FAULT);
        }
    }
    if (fw.state != PN_STATE_ARMED)
        fw.applied_seq = PN_NO_SEQ;                         /* vented: no command drives the valves */
    /* 2. sample every channel and send SAMPLE(seq = k) at once */
    hal_adc_read(s.pot, s.pressure, &s.force);
    s.seq = fw.k;
    s.t_us = fw.k * fw.cfg.period_us;
    s.faults = (uint16_t)(fw.latched | fw.transient | sample_flags(&s));
    s.applied_seq = fw.applied_seq;
    s.state = fw.state;
    fw.transient = 0;
    pn_sample_pack(&s, p);
    fw.last_sample_len = pn_frame_encode(p, PN_SIZE_SAMPLE, fw.last_sample);
    hal_write(fw.last_sample, fw.last_sample_len);
}

void pn_fw_poll(void)
{
    pn_fw_process_rx();
    while (pn_fw_tick_due()) {
        pn_fw_run_tick();
        pn_fw_process_rx();
    }
}

void pn_fw_get_info(pn_fw_info_t *o)
{
    o->k = fw.k;
    o->started = fw.started;
    o->state = fw.state;
    o->latched = fw.latched;
    o->handshake_ok = fw.handshake_ok;
    o->applied_seq = fw.applied_seq;
    o->has_pending = fw.has_pending;
    o->pending_seq = fw.pending_seq;
    o->tick_due = (uint32_t)pn_fw_tick_due();
    o->next_due_us = fw.next_due_us;
    o->boot_id = fw.boot_id;
    o->commands_ok = fw.commands_ok;
    o->commands_rejected = fw.commands_rejected;
    o->commands_ignored = fw.commands_ignored;
    o->rx_corrupt = fw.rx_corrupt;
    o->rx_overflow = rx_overflow;
    o->watchdog_trips = fw.watchdog_trips;
    o->ticks = fw.ticks;
    o->samples_resent = fw.samples_resent;
    o->host_disconnects = fw.host_disconnects;
    o->overruns = fw.overruns;
    o->max_late_us = fw.max_late_us;
}
