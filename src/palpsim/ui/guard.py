"""The trainer's stiffness guard: the stiffest lump the session renders, and why.

The guard is computed once per configuration and rendering method (the trainer
computes every method's at start), from
:func:`palpsim.analysis.stability.stiffness_limit` (the linear sampled-data
stability limit of the rendered lump stiffness with the configuration's rendering
method, with the configuration's own finger; for the nonlinear ``passivity`` method
the simulator's limit, :func:`palpsim.experiments.limit.simulated_stiffness_limit`)
and the configuration's hard cap ``controller.max_stiffness_n_per_m`` (which the user
may set lower). The smaller one binds. A case with any stiffness above it is refused
with a message that gives the limit in N/mm,
which of the two binds and why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..params import DeviceConfig, ParameterError

__all__ = ["StiffnessGuard", "stiffness_guard", "rendering_text", "STABILITY", "CAP"]

STABILITY = "stability"
"""``StiffnessGuard.binding``: the computed stability limit is the smaller one."""
CAP = "cap"
"""``StiffnessGuard.binding``: ``controller.max_stiffness_n_per_m`` is the smaller one."""

_CAP_KEY = "controller.max_stiffness_n_per_m"


def _n_per_mm(k_n_per_m: float, digits: int = 3) -> str:
    return f"{k_n_per_m / 1000.0:.{digits}g} N/mm"


def _ms(t_s: float) -> str:
    return f"{t_s * 1e3:g} ms"


@dataclass(frozen=True, slots=True)
class StiffnessGuard:
    """The stiffness guard of one configuration.

    Attributes
    ----------
    limit_n_per_m : float
        Largest accepted Kn, Kt and soft-region Kn (N/m): the smaller of the
        two below.
    source : str
        One human sentence: where the limit comes from, with the values.
    binding : str
        ``"stability"`` or ``"cap"``: which of the two is the limit.
    stability_limit_n_per_m : float
        ``stiffness_limit(cfg)`` (N/m).
    cap_n_per_m : float
        ``controller.max_stiffness_n_per_m`` of the configuration (N/m).
    analysis : str
        The analysis behind the stability limit, with the configuration's
        values (period, Q filter, finger).
    """

    limit_n_per_m: float
    source: str
    binding: str
    stability_limit_n_per_m: float
    cap_n_per_m: float
    analysis: str

    def _reason(self) -> str:
        """'the ... limit, X N/mm (why); consequence' for a refusal message."""
        lim = _n_per_mm(self.limit_n_per_m)
        if self.binding == STABILITY:
            if self.stability_limit_n_per_m <= 0.0:
                why = ("already the grid's softest lump oscillates" if "simulator" in
                       self.analysis else "the force loop is unstable even without a lump")
                return (f"the stability limit of this configuration, {lim} ({self.analysis}: "
                        f"{why}); no lump stiffness renders steadily")
            return (f"the stability limit of this configuration, {lim} ({self.analysis}); "
                    "a stiffer lump would oscillate")
        return (f"the configured cap {_CAP_KEY} = {lim} (the configuration's hard limit; "
                f"the stability limit of this configuration is higher, "
                f"{_n_per_mm(self.stability_limit_n_per_m)}, {self.analysis}); lower the "
                f"stiffness or raise {_CAP_KEY} in the configuration file")

    def violations(self, tissue) -> list[str]:
        """One line per stiffness of ``tissue`` above the guard (empty if none)."""
        if tissue is None:
            return []
        out = []
        for i, lump, _, what, k in tissue.stiffnesses():
            if k <= self.limit_n_per_m:
                continue
            who = lump.name if i < 0 else f"lump {lump.name!r}" if lump.name else f"lumps[{i}]"
            ks, ls = _n_per_mm(k), _n_per_mm(self.limit_n_per_m)
            if ks == ls:  # e.g. 574 against 573.6 N/m: show the difference
                ks = _n_per_mm(k, 6)
            out.append(f"{who} {what} = {ks} exceeds")
        return out

    def check(self, tissue) -> None:
        """Raise ParameterError (the refusal message) if any stiffness is above the guard."""
        bad = self.violations(tissue)
        if not bad:
            return
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise ParameterError(f"case refused: {self.plain(tissue)} Why: {bad[0]} "
                             f"{self._reason()}{more}")

    def plain(self, tissue) -> str:
        """What to change, in plain words (the refusal's first sentence; its reason,
        with the analysis behind it, follows after "Why:")."""
        lim = _n_per_mm(self.limit_n_per_m)
        if self.limit_n_per_m <= 0.0:
            return ("this device cannot render any lump steadily with these settings; "
                    "choose another rendering method or remove the lumps.")
        names = [(lump.name if i < 0 else f"lump {lump.name!r}" if lump.name
                  else f"lumps[{i}]") + f" {what}"
                 for i, lump, _, what, k in tissue.stiffnesses() if k > self.limit_n_per_m]
        which = names[0] if len(names) == 1 else f"{names[0]} and {len(names) - 1} more"
        return f"too stiff for this device: lower {which} to at most {lim}."

    def to_dict(self) -> dict:
        """JSON-ready fields for the trainer's ``init`` message."""
        return {"limit_n_per_m": self.limit_n_per_m, "binding": self.binding,
                "stability_limit_n_per_m": self.stability_limit_n_per_m,
                "cap_n_per_m": self.cap_n_per_m, "source": self.source}


def rendering_text(cfg: DeviceConfig) -> str:
    """The rendering method of ``cfg`` and its values, for the guard's sentences."""
    rd = cfg.rendering
    if rd.method == "damped":
        return f"'damped' (contact damping {rd.contact_damping_n_s_per_m:g} N s/m)"
    if rd.method == "coupling":
        return (f"'coupling' (kc = {_n_per_mm(rd.coupling_stiffness_n_per_m)}, bc = "
                f"{rd.coupling_damping_n_s_per_m:g} N s/m; a lump is felt at most as stiff "
                f"as kc)")
    if rd.method == "passivity":
        return (f"'passivity' (damper cap {rd.passivity_max_damping_n_s_per_m:g} N s/m)")
    return "'paper' (Eq. 5)"


def stiffness_guard(cfg: DeviceConfig) -> StiffnessGuard:
    """The stiffness guard of ``cfg``: min(``stiffness_limit(cfg)``, the configured cap).

    Calls :func:`palpsim.analysis.stability.stiffness_limit` once (the linear
    stability analysis of the sampled force loop with ``cfg``'s finger).
    """
    c, op = cfg.controller, cfg.operator
    method = rendering_text(cfg)
    if cfg.rendering.method == "passivity":
        # the passivity controller is nonlinear (it acts only when the port's energy turns
        # negative): its limit is the simulator's, by the one stability detector
        from ..experiments.limit import simulated_stiffness_limit

        lim = simulated_stiffness_limit(cfg)
        k_stab = float(lim.limit_n_per_m[0])
        kind = (f"the simulator's stability limit (the one detector on the stability "
                f"probe's press, grid from {lim.grid_n_per_m[0] / 1e3:g} N/mm)")
    else:
        from ..analysis.stability import stiffness_limit

        k_stab = float(stiffness_limit(cfg))
        kind = "linear analysis of the sampled force loop"
    if math.isnan(k_stab):
        raise ParameterError("stiffness guard: the stability analysis of this configuration "
                             "returned NaN")
    k_stab = max(0.0, k_stab)
    cap = float(cfg.controller.max_stiffness_n_per_m)
    analysis = (f"{kind}, Ts = {_ms(c.control_period_s)}, "
                f"Tq = {_ms(c.q_time_constant_s)}, rendering {method}, with this "
                f"configuration's finger {op.finger_mass_kg:g} kg, "
                f"{op.finger_stiffness_n_per_m:g} N/m, {op.finger_damping_n_s_per_m:g} N s/m")
    on_silicone = ", on the silicone breast model" if cfg.breast_model.contact == "silicone" \
        else ""
    analysis += on_silicone
    stab_txt = (f"{'simulated' if cfg.rendering.method == 'passivity' else 'linear'} "
                f"stability limit of this configuration (Ts = {_ms(c.control_period_s)}, "
                f"Tq = {_ms(c.q_time_constant_s)}, rendering {method}, finger "
                f"{op.finger_mass_kg:g} kg, {op.finger_stiffness_n_per_m:g} N/m, "
                f"{op.finger_damping_n_s_per_m:g} N s/m"
                f"{on_silicone})")
    if k_stab <= cap:
        source = (f"{stab_txt}: {_n_per_mm(k_stab)}; it binds, below the configured cap "
                  f"{_CAP_KEY} = {_n_per_mm(cap)}")
        return StiffnessGuard(k_stab, source, STABILITY, k_stab, cap, analysis)
    from ..analysis.stability import K_CAP_N_PER_M

    stab_val = (f"stable up to the analysis' ceiling, {_n_per_mm(k_stab)}"
                if k_stab >= K_CAP_N_PER_M else _n_per_mm(k_stab))
    source = (f"configured cap {_CAP_KEY} = {_n_per_mm(cap)}; it binds, below the "
              f"{stab_txt}: {stab_val}")
    return StiffnessGuard(cap, source, CAP, k_stab, cap, analysis)
