"""The controller's parameters (SI) and their validation: T_c, T_J, the adaptation law's
alpha and sigma (eq 13), K_P and K_0 (eq 12), the damping of eq 38, gamma (eq 7), diagnostics,
the event trigger and the backend.

A job file's ``controller:`` keys (file units) are declared in :class:`rakcd.core.job.schema.Controller`;
:mod:`rakcd.core.job.build` turns them into :class:`ControllerParams`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rakcd.errors import RakcdError


class ControllerError(RakcdError, ValueError):
    """Controller parameters are invalid."""


@dataclass
class ControllerParams:
    """Controller parameters (SI units; the job file gives them in its own labelled units).

    period: control period T_c (s).
    jacobian_period: T_J (s), a multiple of T_c; None = never (G-hat from Theta(0) for the whole run).
    delay: use G-hat one T_J late (eq 39).
    alpha: integral adaptation coefficient of eq 13 (in SI error units).
    sigma: leakage coefficient of eq 13 (1/s).
    kp, k0: diagonals of K_P and K_0 (m x m diagonal matrices; a scalar applies to every row).
    beta0, w0: damping of eq 38.
    gamma: null-space weight of eq 7.
    damping: "manipulability" (eq 38), "singular_value" (beta from the smallest singular value
        s_min of J: beta0 (1 - (s_min / sv0)^2) below sv0), or "none" (eq 35).
    sv0: threshold of the singular-value damping.
    diagnostics: "full" (||H||, det J, bound q/k each cycle: one extra Jacobian and SVD),
        "basic" (E, beta, w, ||K||), or "off".
    baseline: the comparison law: fixed K = baseline_k I and an exact pseudoinverse every cycle.
    jacobian_update: "periodic" (every T_J, eq 39) or "event" (:mod:`rakcd.core.controller.trigger`: when the
        estimated mismatch rate reaches a threshold; T_J, if given, is then the longest interval,
        and the new G-hat is used at once).
    event_threshold_m_s, event_threshold_rad_s: the event trigger's thresholds on the unpredicted
        task velocity of length rows (m/s) and angle rows (rad/s).
    event_min_cycles: least spacing of two event-triggered updates (cycles).
    backend: "auto" (compiled where the C kernels were built, unless diagnostics are full), "numpy" or
        "compiled" (refused later if the posture or the install cannot run it).
    """

    period: float = 0.002
    jacobian_period: float | None = 0.1
    delay: bool = True
    alpha: float = 1e9
    sigma: float = 0.7
    kp: float | list[float] = 0.0
    k0: float | list[float] = 0.0
    beta0: float = 0.007
    w0: float = 0.015
    gamma: float = 1.0
    damping: str = "manipulability"
    sv0: float = 0.05
    diagnostics: str = "basic"
    baseline: bool = False
    baseline_k: float = 200.0
    jacobian_update: str = "periodic"
    event_threshold_m_s: float = 0.035
    event_threshold_rad_s: float = 0.05
    event_min_cycles: int = 1
    backend: str = "auto"

    def validate(self) -> None:
        """Refuse parameters the controller cannot run with (raises ControllerError): for values
        set in code (rakc sim's and the sweeps' overrides, live mode, tests). A job file's keys are
        checked first by :class:`rakcd.core.job.schema.Controller` (the same rules in file units, with
        the line, and the job file's magnitude bounds besides); tests/unit/test_job_schema.py holds
        the two to the same defaults and rules."""
        def pos(name: str, v: float, strict: bool = True) -> None:
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0 or (strict and v == 0):
                raise ControllerError(f"{name} must be a {'positive' if strict else 'non-negative'} finite number, got {v!r}")

        pos("period", self.period)
        if self.jacobian_period is not None:
            pos("jacobian_period", self.jacobian_period)
            nu = self.jacobian_period / self.period
            if abs(nu - round(nu)) > 1e-6 or round(nu) < 1:
                raise ControllerError(f"jacobian_period ({self.jacobian_period * 1e3:g} ms) must be a whole multiple of the period ({self.period * 1e3:g} ms)")
        pos("alpha", self.alpha)
        pos("sigma", self.sigma, strict=False)
        pos("beta0", self.beta0, strict=False)
        pos("w0", self.w0)
        pos("gamma", self.gamma, strict=False)
        pos("sv0", self.sv0)
        pos("baseline_k", self.baseline_k)
        if self.damping not in ("manipulability", "singular_value", "none"):
            raise ControllerError(f"damping must be manipulability, singular_value or none, got {self.damping!r}")
        if self.jacobian_update not in ("periodic", "event"):
            raise ControllerError(f"jacobian_update must be periodic or event, got {self.jacobian_update!r}")
        pos("event_threshold_m_s", self.event_threshold_m_s)
        pos("event_threshold_rad_s", self.event_threshold_rad_s)
        if isinstance(self.event_min_cycles, bool) or not isinstance(self.event_min_cycles, int) or self.event_min_cycles < 1:
            raise ControllerError(f"event_min_cycles must be a whole number >= 1, got {self.event_min_cycles!r}")
        if self.backend not in ("auto", "numpy", "compiled"):
            raise ControllerError(f"backend must be auto, numpy or compiled, got {self.backend!r}")
        if self.backend == "compiled" and self.diagnostics == "full":
            raise ControllerError("backend compiled does not compute full diagnostics: use basic or off, or backend numpy")
        if self.diagnostics not in ("full", "basic", "off"):
            raise ControllerError(f"diagnostics must be full, basic or off, got {self.diagnostics!r}")
        for name, v in (("kp", self.kp), ("k0", self.k0)):
            vals = v if isinstance(v, (list, tuple)) else [v]
            for x in vals:
                pos(name, x, strict=False)

    @property
    def nu(self) -> int | None:
        """Cycles per pseudoinverse update (None = never)."""
        if self.baseline:
            return 1
        return None if self.jacobian_period is None else int(round(self.jacobian_period / self.period))
