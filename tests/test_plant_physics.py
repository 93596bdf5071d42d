"""Physics of the simulated rig, checked against independent calculations."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pncli.plant.chamber import chamber_rates
from pncli.plant.layout import P, pack_params
from pncli.plant.rig import SimulatedRig
from pncli.pneumatics import R_GAS, iso6358_flow


def params_vector(rig, **changes):
    p = pack_params(rig).copy()
    for k, v in changes.items():
        p[P[k]] = v
    return p


def test_orifice_flow_continuous_at_critical_ratio_and_laminar_limit(rig):
    v = rig.valve
    pu, T = 3.0e5, 293.15
    C, b, rl = v.supply_conductance_m3_per_s_Pa, v.supply_critical_ratio, v.laminar_ratio
    q = lambda r: iso6358_flow(pu, r * pu, T, C, b, rl)
    qc = C * 1.185 * pu  # choked flow, ISO 6358
    for r0 in (b, rl):
        eps = 1e-9
        assert abs(q(r0 - eps) - q(r0 + eps)) < 1e-6 * qc
    assert q(0.1) == pytest.approx(qc, rel=1e-12)
    rs = np.linspace(0, 1, 2001)
    qs = np.array([q(r) for r in rs])
    assert np.all(np.diff(qs) <= 1e-18) and qs[-1] == 0.0


def test_blocked_chamber_fills_along_the_orifice_law(rig):
    """Constant volume, adiabatic, valve open: the project's chamber balance against an
    independent pressure-form integration written here from ISO 6358."""
    prm = params_vector(rig, HT=0.0)
    V = 2.0e-6
    pa, ps, Ts = prm[P.PA], prm[P.PS], prm[P.TS]
    C, b = prm[P.CS], prm[P.BS]
    m0 = pa * V / (R_GAS * Ts)

    def project(t, y):
        q, dT, _, _ = chamber_rates(y[0], y[1], V, 0.0, 1, prm)
        return [q, dT]

    def independent(t, y):
        p = y[0]
        r = p / ps
        flow = C * 1.185 * ps * math.sqrt(293.15 / Ts)
        if r > b:
            flow *= math.sqrt(max(0.0, 1 - ((r - b) / (1 - b)) ** 2)) if r < 0.995 else \
                math.sqrt(1 - ((0.995 - b) / (1 - b)) ** 2) * (1 - r) / 0.005
        return [1.4 * 287.05 * Ts * flow / V]  # dp/dt of adiabatic filling at supply temperature

    t = np.linspace(0, 0.08, 81)
    a = solve_ivp(project, (0, 0.08), [m0, Ts], t_eval=t, rtol=1e-10, atol=[1e-15, 1e-9], method="LSODA")
    p_a = a.y[0] * R_GAS * a.y[1] / V
    bsol = solve_ivp(independent, (0, 0.08), [pa], t_eval=t, rtol=1e-10, atol=1e-6, method="LSODA")
    np.testing.assert_allclose(p_a, bsol.y[0], rtol=2e-4)
    assert np.all(np.diff(p_a) >= -1e-2)  # Pa: solver noise near the supply
    assert p_a[-1] > 0.99 * ps and p_a[-1] <= ps * (1 + 1e-9)


def test_closed_chamber_conserves_mass_and_follows_the_adiabat(rig):
    """No flow (zero conductance), no heat transfer, moving piston: m constant, p V^k constant."""
    prm = params_vector(rig, HT=0.0, CS=1e-30, CE=1e-30)
    V0, w = 2.0e-6, 40.0
    Vf = lambda t: V0 * (1 + 0.3 * math.sin(w * t))
    Vd = lambda t: V0 * 0.3 * w * math.cos(w * t)
    T0 = 293.15
    m0 = 2.0e5 * V0 / (R_GAS * T0)

    def f(t, y):
        q, dT, _, _ = chamber_rates(y[0], y[1], Vf(t), Vd(t), 0, prm)
        return [q, dT]

    s = solve_ivp(f, (0, 0.5), [m0, T0], rtol=1e-11, atol=[1e-18, 1e-10], dense_output=True)
    t = np.linspace(0, 0.5, 200)
    m, T = s.sol(t)
    V = np.array([Vf(x) for x in t])
    p = m * R_GAS * T / V
    assert np.max(np.abs(m / m0 - 1)) < 1e-12
    np.testing.assert_allclose(p * V ** 1.4, p[0] * V[0] ** 1.4, rtol=1e-7)


def test_plant_mass_balance_matches_the_port_flows(rig):
    s = SimulatedRig(rig, seed=0, initial="home")
    m0 = s.x[12:18].copy()
    rng = np.random.default_rng(5)
    for _ in range(100):
        s.step(0.3 + 0.3 * rng.random(6))
    dm = s.x[12:18] - m0
    flows = s.x[32:38] - s.x[38:44]
    np.testing.assert_allclose(dm, flows, rtol=1e-6, atol=1e-14)


def test_end_stops_hold(rig):
    s = SimulatedRig(rig, seed=0, initial="vented")
    s.set_link_force(lambda t: np.full(6, 20.0))  # 20 N pushing every rod in
    for _ in range(100):
        s.step(np.zeros(6))
    rod = s.truth()["rod_m"]
    assert np.all(np.isfinite(s.x))
    assert np.all(rod > -0.3e-3) and np.all(rod < 0)
    s.set_link_force(None)
    for _ in range(150):
        s.step(np.ones(6))  # full supply: rods driven onto the extended stop
    tr = s.truth()
    assert np.all(np.isfinite(s.x))
    assert np.all(tr["rod_m"] < rig.cylinder.stroke_m + 0.3e-3)
    assert np.all(tr["rod_m"] > rig.cylinder.stroke_m - 0.3e-3)
    assert np.all(np.abs(tr["rod_velocity_m_per_s"]) < 1e-3)


def test_valve_delay_is_visible_in_the_pressure_response(rig):
    def first_period_rise(delay):
        r = dataclasses.replace(rig, valve=dataclasses.replace(rig.valve, opening_delay_s=delay))
        s = SimulatedRig(r, seed=0, initial="vented")
        p0 = s.truth()["pressure_Pa"].copy()
        s.step(np.ones(6))
        return float(np.mean(s.truth()["pressure_Pa"] - p0)), s
    rise2, s2 = first_period_rise(0.002)
    rise4, _ = first_period_rise(0.004)
    # choked filling at a nearly constant rate: the rise scales with the open time (8 ms vs 6 ms)
    assert rise2 / rise4 == pytest.approx(8 / 6, rel=0.1)
    assert s2.truth()["valve_open_fraction"] == pytest.approx(np.full(6, 0.8), abs=1e-9)


def test_short_pulses_are_swallowed_by_the_valve_delays(rig):
    """A 1 ms coil pulse is shorter than the 2 ms opening delay minus the 1.5 ms closing delay: no flow."""
    s = SimulatedRig(rig, seed=0, initial="vented")
    s.step(np.full(6, 0.04))  # 0.4 ms on: opening at 2.0 ms, closing at 1.9 ms -> swallowed
    assert np.all(s.truth()["valve_open_fraction"] == 0.0)
    s.step(np.full(6, 0.3))   # 3 ms on: open from 2.0 to 4.5 ms
    assert s.truth()["valve_open_fraction"] == pytest.approx(np.full(6, 0.25), abs=1e-9)


def test_same_seed_same_sensor_stream(rig):
    def stream(seed):
        s = SimulatedRig(rig, seed=seed, initial="home")
        out = []
        for k in range(50):
            s.step(np.full(6, 0.4))
            rod, p, f = s.measure()
            out.append(np.concatenate([rod, p, [f]]))
        return np.array(out)
    a, b, c = stream(7), stream(7), stream(8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_sensors_quantise_to_their_resolution(rig):
    s = SimulatedRig(rig, seed=3, initial="home")
    rod, p, f = s.measure()
    res = rig.sensors.pot_resolution_m
    np.testing.assert_allclose(rod / res, np.round(rod / res), atol=1e-6)
    np.testing.assert_allclose(p / rig.sensors.pressure_resolution_Pa,
                               np.round(p / rig.sensors.pressure_resolution_Pa), atol=1e-6)


def test_home_initial_state_holds_still(rig):
    """At home with the static holding pressures the platform is at rest (springs + gravity balanced)."""
    s = SimulatedRig(rig, seed=0, initial="home")
    from pncli.plant import core as c
    out = np.empty(c.NX)
    ws = c.make_workspace()
    c.rhs(s.x, np.zeros(6, dtype=np.int64), 0.0, np.zeros(6), s.prm, s._base, s._plat, s._L0, s._fing, out, ws)
    assert np.max(np.abs(out[6:12])) < 1e-6  # accelerations


def test_layouts_are_derived_from_the_declared_fields(rig):
    """The state and parameter layouts: contiguous offsets, scale per entry, parameters from RigParams."""
    from pncli.plant.layout import NP, NX, PARAM_FIELDS, STATE_BLOCKS, STATE_SCALE, X

    k = 0
    for b in STATE_BLOCKS:
        assert X[b.name] == k
        assert np.all(STATE_SCALE[k:k + b.size] == b.scale)
        k += b.size
    assert NX == k == STATE_SCALE.size == 44
    p = pack_params(rig)
    assert p.shape == (NP,) == (len(PARAM_FIELDS),)
    assert p[P.AREA] == rig.cylinder.area_m2 and p[P.BPAD] == rig.finger.pad_damping_N_s_per_m
    assert p[P.PS] == rig.supply.pressure_gauge_Pa + rig.supply.atmosphere_Pa
    # a chamber's air mass is of the order of its scale (the integrator's atol = rtol * scale)
    s = SimulatedRig(rig, seed=0, initial="home")
    m = s.x[X.MASS:X.MASS + 6]
    assert np.all(0.2 < m / STATE_SCALE[X.MASS]) and np.all(m / STATE_SCALE[X.MASS] < 5.0)


def test_entry_points_are_callable_from_compiled_code(rig):
    """core.step_period and core.aux_outputs inside an @njit function: the same period as SimulatedRig.step."""
    from numba import njit

    from pncli.plant import core

    @njit
    def one_period(x, duties, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v,
                   prm, base, plat, L0, fing, max_step, atol, open_time, d_out, f_in, f_out, stats):
        z6 = np.zeros(6)
        core.step_period(x, duties, T, t_on, t_off, res, coil_prev, valve_now, ev_t, ev_s, ev_n, seg_t, seg_v,
                         0.0, 0.0, z6, z6, prm, base, plat, L0, fing, max_step, atol, open_time, d_out,
                         f_in, f_out, stats)
        return core.aux_outputs(x, valve_now, 0.0, z6, prm, base, plat, L0, fing)[0]

    a = SimulatedRig(rig, seed=0, initial="home")
    b = SimulatedRig(rig, seed=0, initial="home")
    d = np.array([0.2, 0.5, 0.7, 0.3, 0.9, 0.4])
    a.step(d)
    v = rig.valve
    rod = one_period(b.x, d, b.period_s, v.opening_delay_s, v.closing_delay_s, v.pwm_resolution_s, b._coil_prev,
                     b._valve_now, b._ev_t, b._ev_s, b._ev_n, b._seg_t, b._seg_v, b.prm, b._base, b._plat, b._L0,
                     b._fing, rig.integrator.max_step_s, core.ATOL, b._open_time, np.empty(6), np.empty(6),
                     np.empty(6), np.zeros(3, dtype=np.int64))
    np.testing.assert_array_equal(b.x, a.x)
    np.testing.assert_array_equal(rod, a.truth()["rod_m"])


def test_rhs_chamber_terms_match_the_readable_chamber_balance(rig):
    """The right-hand side's fast chamber form (chamber.valve_flow, temperature_rate) against chamber_rates."""
    from pncli.kinematics._kernels import leg_vectors, twist_jacobian
    from pncli.plant.layout import NX, X
    from pncli.plant.rhs import make_workspace, rhs

    s = SimulatedRig(rig, seed=0, initial="home")
    rng = np.random.default_rng(7)
    c = rig.cylinder
    for _ in range(20):
        x = s.x.copy()
        x[X.POS:X.POS + 3] += rng.uniform(-2e-3, 2e-3, 3)
        x[X.VEL:X.VEL + 6] = rng.normal(0, 0.05, 6)
        x[X.MASS:X.MASS + 6] *= rng.uniform(0.3, 3.0, 6)      # both flow directions through both ports
        x[X.TEMP:X.TEMP + 6] = rng.uniform(260.0, 340.0, 6)
        valve = rng.integers(0, 2, 6)
        out = np.empty(NX)
        rhs(x, valve, 0.0, np.zeros(6), s.prm, s._base, s._plat, s._L0, s._fing, out, make_workspace())
        L, n, r = leg_vectors(x[0:6], s._base, s._plat)
        ld = twist_jacobian(n, r) @ x[X.VEL:X.VEL + 6]
        for i in range(6):
            V = c.dead_volume_m3 + c.area_m2 * (L[i] - s._L0[i])
            q, dT, q_in, q_out = chamber_rates(x[X.MASS + i], x[X.TEMP + i], V, c.area_m2 * ld[i], valve[i], s.prm)
            np.testing.assert_allclose([out[X.MASS + i], out[X.M_IN + i], out[X.M_OUT + i]], [q, q_in, q_out],
                                       rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(out[X.TEMP + i], dT, rtol=1e-9, atol=1e-9)
