"""What the experiments share before and around their own part: the lift, the reference model."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pncli.compliance.servo import compensation_tf, reference_lag_s, reference_lead_tf, servo_compliance_rate
from pncli.config.schema import param
from pncli.errors import PncliError

__all__ = ["DisplayLawParams", "lift_reference", "require_identified_calibration", "use_reference_model",
           "use_servo_compensation", "validate_display_law"]


@dataclass(frozen=True)
class DisplayLawParams:
    """The parameters of the compliance law (Eq. 1's C1 and Eq. 11's compensation) that the
    compliance experiments share; each experiment's own parameters extend them."""

    wn_rad_per_s: tuple[float, ...] = param((8.0,) * 6, unit="rad/s", positive=True,
                                            help="reference model of the position servo (Eq. 1)")
    zeta: tuple[float, ...] = param((1.0,) * 6, unit="1", positive=True,
                                    help="equal on x, y, z: Eq. 13's argument needs the same C1 on the three axes")
    servo_compensation: float = param(0.0, unit="1", min=0.0, max=1.0,
                                      help="fraction of the servo's own compliance cancelled (0: the paper's Eq. 11)")
    reference_lead: float = param(0.0, unit="1", min=0.0, max=1.0,
                                  help="fraction of the reference model's lag cancelled on Eq. 11's displacement "
                                       "(0: the paper's Eq. 11)")
    servo_lag_s: tuple[float, ...] = param((0.0,) * 3, unit="s", min=0.0, max=0.2,
                                           help="the servo's lag behind its reference model on x, y, z "
                                                "(`pncli run step-response` metric lag_behind_model_s)")
    compensation_filter_s: float = param(0.1, unit="s", positive=True,
                                         help="time constant of the compensation's derivative filter")


def use_reference_model(ctx, wn_rad_per_s, zeta, where) -> None:
    """Put the experiment's Eq. 1 parameters (ω_n, ζ per axis) into the controller's.

    Both need 6 entries (x, y, z, roll, pitch, yaw); the positivity is checked where the
    experiment file is loaded.
    """
    if len(wn_rad_per_s) != 6 or len(zeta) != 6:
        raise PncliError(f"{where}: 'parameters.wn_rad_per_s' and 'parameters.zeta' need 6 entries "
                         "(x, y, z, roll, pitch, yaw)")
    ctx.cp = dataclasses.replace(ctx.cp, wn_rad_per_s=tuple(wn_rad_per_s), zeta=tuple(zeta))


def require_identified_calibration(ctx, gamma: float, where) -> None:
    """Refuse the servo compensation (``γ > 0``) on a link impedance that was never identified.

    The compensation cancels ``γ τ`` of the servo's compliance with ``τ`` from ``K_imp``; with Eq. 4's
    model on a rig that is not its nominal model, the display then resonates (docs/compliance.md).
    """
    if gamma > 0 and ctx.calibration_origin == "model":
        raise PncliError(f"{where}: servo_compensation = {gamma:g} needs an identified link impedance: pass "
                         "--calibration FILE (from `pncli identify --save`) or run a packaged --rig preset on the "
                         "simulator; or set servo_compensation = 0 (the paper's Eq. 11)")


def validate_display_law(ctx, p: DisplayLawParams, where) -> None:
    """The checks of :class:`DisplayLawParams` a compliance experiment makes before anything exists:
    its Eq. 1 parameters (:func:`use_reference_model`), ``servo_lag_s`` on x, y, z, and an
    identified impedance for ``γ > 0`` (:func:`require_identified_calibration`)."""
    use_reference_model(ctx, p.wn_rad_per_s, p.zeta, where)
    if len(p.servo_lag_s) != 3:
        raise PncliError(f"{where}: 'parameters.servo_lag_s' needs 3 entries (x, y, z), got {len(p.servo_lag_s)}")
    require_identified_calibration(ctx, p.servo_compensation, where)


def use_servo_compensation(loop, ctx, gamma: float, T_f_s: float, K_imp_N_per_m: float, rho: float = 0.0,
                           T_d_s=(0.0, 0.0, 0.0)) -> None:
    """Give the compliance block ``loop`` the display's compensation (``γ = ρ = 0``: none, the paper's Eq. 11).

    ``γ C_s``: ``τ`` from the calibration's ``K_imp``, the geometry's ``JᵀJ`` at home and the
    controller's ``C1``; ``ρ C_r``: ``T_r`` from the reference model and the servo's measured lag
    ``T_d`` behind it (:mod:`pncli.compliance.servo`).
    The rig's truth is never read.
    """
    wn, zeta = np.asarray(ctx.cp.wn_rad_per_s[:3]), np.asarray(ctx.cp.zeta[:3])
    comp = None
    if gamma > 0:
        comp = compensation_tf(gamma, servo_compliance_rate(K_imp_N_per_m, np.diag(ctx.geometry.jtj())[:3],
                                                            wn, zeta), T_f_s)
    lead = reference_lead_tf(rho, reference_lag_s(wn, zeta), T_f_s, np.asarray(T_d_s, float)) if rho > 0 else None
    loop.set_compensation(comp, lead)


def lift_reference(h0: np.ndarray, lift_s: float):
    """``H_r(t)``: a cosine blend from the resting pose ``h0`` to home over ``lift_s``."""
    h0 = np.asarray(h0, float).copy()

    def ref(t: float) -> np.ndarray:
        a = min(max(t / lift_s, 0.0), 1.0)
        return h0 * (0.5 + 0.5 * np.cos(np.pi * a))

    return ref
