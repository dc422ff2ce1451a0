"""Pressing at three depths over a deep inclusion (3 axes, beyond the paper).

The simulated finger presses at the skin over an inclusion (by default a fixed
carcinoma 15 mm across, its centre 20 mm deep, in a 40 mm breast:
:func:`palpsim.tissue.depth.breast_bed`) to three indentations, one per pressure level
(light, medium, deep), with the 3-axis device rendering the tissue in its closed loop.
The same presses run on the same bed with the inclusion made of the surrounding
glandular tissue (no inclusion, the same table shape): the two recorded
force-indentation curves give, per press, how much larger the force and the stiffness
(the slope of the curve at the deepest part of the press) are over the inclusion. A
press shows the inclusion when that stiffness contrast reaches the stiffness Weber
fraction (:func:`palpsim.targets.verdicts.perceptible`).

The force is the one the finger feels through the device (the operator force along z),
the indentation the encoder's: the device's own lag and errors are in the curves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..operator import Press
from ..params import DeviceConfig, ParameterError, three_axis
from ..simulate.run import SETTLE_S, simulate_batch
from ..targets.verdicts import STIFFNESS_WEBER_FRACTION, perceptible
from ..tissue import Tissue
from ..tissue.depth import Inclusion, breast_bed, deep_carcinoma

STIFFNESS_FIT = "F = a + b d + c d^2 over the loading ramp, stiffness b + 2 c d_max"
"""How a press' stiffness is measured: the slope at the deepest indentation of a
least-squares quadratic through the whole loading curve. A local slope over the last
part of a light press is dominated by the device's force noise (a light press is about
0.2 N, the piston's friction 0.05-0.08 N); a fit of the Hertz form c d^1.5 would
assume the contrast the same along the press, which a deep inclusion is not."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """Settings of the depth press.

    depths_m: intended indentations of the three presses (m), one per level with the
    default level bounds (5 and 10 mm); ramp_s, hold_s: each press' ramp and hold;
    diameter_m, depth_m: the inclusion's diameter and the depth of its centre.
    """

    depths_m: tuple[float, ...] = (0.0035, 0.0075, 0.0140)
    ramp_s: float = 2.0
    hold_s: float = 1.0
    diameter_m: float = 0.015
    depth_m: float = 0.020
    config: DeviceConfig | None = None
    seed: int = 16
    bed_kw: dict = field(default_factory=dict)

    def operator(self) -> Press:
        return Press(position_m=(0.0, 0.0), depths_m=self.depths_m, ramp_s=self.ramp_s,
                     hold_s=self.hold_s)

    def tissues(self) -> tuple[Tissue, Tissue]:
        """(with the inclusion, with the inclusion made of the surrounding tissue)."""
        inc = deep_carcinoma(self.diameter_m, self.depth_m)
        same = Inclusion(inc.center_m, inc.semi_axes_m, "glandular", name="none")
        return (Tissue(bed=breast_bed((inc,), **self.bed_kw)),
                Tissue(bed=breast_bed((same,), **self.bed_kw)))


@dataclass(frozen=True)
class Press1:
    """One press of one variant: its loading curve and what it reached."""

    indentation_m: np.ndarray
    force_n: np.ndarray
    max_indentation_m: float
    hold_force_n: float
    stiffness_n_per_m: float


def _press(t: np.ndarray, depth: np.ndarray, force: np.ndarray, t0: float, scn: Scenario
           ) -> Press1:
    load = (t >= t0) & (t < t0 + scn.ramp_s) & (depth > 0.0)
    hold = (t >= t0 + scn.ramp_s + 0.3 * scn.hold_s) & (t < t0 + scn.ramp_s + scn.hold_s)
    d, f = depth[load], force[load]
    d_max = float(np.mean(depth[hold]))
    if len(d) < 5:
        raise ParameterError("depth press: too few samples on the loading ramp")
    c2, c1, _ = np.polyfit(d, f, 2)
    return Press1(d, f, d_max, float(np.mean(force[hold])), float(c1 + 2.0 * c2 * d_max))


def run(scn: Scenario | None = None) -> dict:
    """Run the two variants and compare them press by press (see the module doc)."""
    scn = scn or Scenario()
    cfg = three_axis(scn.config)
    op = scn.operator()
    with_inc, without = scn.tissues()
    rec = simulate_batch([cfg, cfg], op.duration_s, operator=op, tissue=with_inc,
                         tissues=[with_inc, without], seed=scn.seed, settle_s=SETTLE_S)
    bed = with_inc.bed
    presses = []
    for j in (0, 1):
        r = rec.variant(j)
        t = r.time_s
        depth = bed.surface_z_m - r.channels["encoder_position_m"][:, 2]
        force = -r.channels["operator_force_n"][:, 2]  # what the finger feels, upward
        presses.append([_press(t, depth, force, i * op.period_s, scn)
                        for i in range(len(scn.depths_m))])
    rows = []
    for p_in, p_ref in zip(*presses):
        f_ref = p_ref.hold_force_n  # the two holds' indentations differ by ~0.1 mm
        c_k = p_in.stiffness_n_per_m / p_ref.stiffness_n_per_m - 1.0
        c_law = law_stiffness_contrast(with_inc, without, p_in.max_indentation_m)
        rows.append({"law_stiffness_contrast": c_law,
                     "law_perceptible": perceptible(c_law),
                     "level": bed.level(p_in.max_indentation_m),
                     "indentation_mm": 1e3 * p_in.max_indentation_m,
                     "reference_indentation_mm": 1e3 * p_ref.max_indentation_m,
                     "force_n": p_in.hold_force_n, "reference_force_n": f_ref,
                     "force_contrast": p_in.hold_force_n / f_ref - 1.0,
                     "stiffness_n_per_mm": 1e-3 * p_in.stiffness_n_per_m,
                     "reference_stiffness_n_per_mm": 1e-3 * p_ref.stiffness_n_per_m,
                     "stiffness_contrast": c_k, "perceptible": perceptible(c_k)})
    return {"scenario": scn, "rows": rows, "presses": presses, "bed": bed,
            "weber_fraction": STIFFNESS_WEBER_FRACTION}


def law_stiffness_contrast(with_inc: Tissue, without: Tissue, depth_m: float) -> float:
    """The stiffness contrast of the tissue law itself (no device) at ``depth_m``: the
    slopes dF/dd of the two beds by a central difference of +-2 %."""
    from ..tissue.kernel import bed_normal_force

    def slope(t: Tissue) -> float:
        lumps, regions = t.pack()
        h = 0.02 * depth_m
        return (bed_normal_force(lumps, regions, 0.0, 0.0, depth_m + h)
                - bed_normal_force(lumps, regions, 0.0, 0.0, depth_m - h)) / (2 * h)

    return slope(with_inc) / slope(without) - 1.0


def shows_deep_not_light(result: dict) -> bool:
    """The done-when of the depth press: perceptible at the deep level and not at the
    light one (every press of a level counts)."""
    by = {}
    for r in result["rows"]:
        by.setdefault(r["level"], []).append(r["perceptible"])
    return bool(by.get("deep")) and all(by["deep"]) and bool(by.get("light")) \
        and not any(by["light"])


ASSUMED = {
    # name: (keyword of breast_bed / layer change, low, high); the preset value between
    "fingertip radius (mm)": ("fingertip_radius_m", 0.006, 0.010),
    "fat thickness (mm)": ("fat", 0.005, 0.012),
    "breast thickness (mm)": ("glandular", 0.0205, 0.0405),
    "skin modulus (x)": ("skin", 0.5, 2.0),
}
"""The assumed values of the depth model and the ranges the sensitivity spans (fat and
glandular: the layer's thickness; the breast thickness is that of the glandular layer,
so 30-50 mm in all; skin: its modulus times the factor)."""


def _bed_with(name: str, value: float, inclusion: Inclusion):
    from ..tissue.depth import Bed, Layer

    key = ASSUMED[name][0]
    base = breast_bed((inclusion,))
    if key == "fingertip_radius_m":
        return breast_bed((inclusion,), fingertip_radius_m=value)
    layers = []
    for layer in base.layers:
        if layer.name == key and key == "skin":
            layers.append(Layer(layer.thickness_m, None, layer.modulus_5_pa * value,
                                layer.modulus_20_pa * value, layer.name))
        elif layer.name == key:
            layers.append(Layer(value, layer.material, name=layer.name))
        else:
            layers.append(layer)
    return Bed(tuple(layers), (inclusion,))


def assumption_sensitivity(scn: Scenario | None = None) -> list[dict]:
    """The tissue law's stiffness contrast at the three presses' intended indentations
    with each assumed value at the ends of its range, the others as in the preset, and
    whether the verdict is still "deep yes, light no" (the rendered law only: no device,
    so every row is a few law evaluations)."""
    scn = scn or Scenario()
    inc = deep_carcinoma(scn.diameter_m, scn.depth_m)
    same = Inclusion(inc.center_m, inc.semi_axes_m, "glandular", name="none")
    rows = []
    for name, (_key, lo, hi) in ASSUMED.items():
        for v in (lo, hi):
            with_inc = Tissue(bed=_bed_with(name, v, inc))
            without = Tissue(bed=_bed_with(name, v, same))
            c = [law_stiffness_contrast(with_inc, without, d) for d in scn.depths_m]
            levels = [with_inc.bed.level(d) for d in scn.depths_m]
            shown = [perceptible(x) for x in c]
            ok = all(s for s, lv in zip(shown, levels) if lv == "deep") and \
                not any(s for s, lv in zip(shown, levels) if lv == "light")
            shown_v = v if "(x)" in name else 1e3 * (
                v + 0.0095 if name.startswith("breast") else v)  # total: skin + fat + v
            rows.append({"assumption": name, "value": shown_v,
                         "contrasts": c, "levels": levels, "deep_not_light": ok})
    return rows
