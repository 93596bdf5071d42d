"""Compliance display (paper §3.3-3.4): contact point and force from the servo, Eq. 11 control."""

from pncli.compliance.contact import ContactEstimate, ContactEstimator, contact_from_wrench
from pncli.compliance.stiffness import STIFFNESS_RULES, axis_stiffness, compliance_matrix

__all__ = ["ContactEstimate", "ContactEstimator", "contact_from_wrench", "STIFFNESS_RULES",
           "axis_stiffness", "compliance_matrix"]
