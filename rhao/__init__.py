"""Per-slot closed-loop methods: the EKF, RHAO's four blocks, RHAO, rhao-ls and baselines B1-B4; a method of
your own is any `Policy` subclass, named to `compare` as ``package.module:Class`` (docs/methods.md)."""

from .policy import RHAO, Decision, Observation, Policy, RHAOMonotone, RHAOSettings
from .simulate import POLICIES, Trace, make_policy, method_name, run, simulate

__all__ = ["POLICIES", "RHAO", "Decision", "Observation", "Policy", "RHAOMonotone", "RHAOSettings", "Trace",
           "make_policy", "method_name", "run", "simulate"]
