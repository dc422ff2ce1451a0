"""What the free-space force of the preset is made of (docs/rendering.md).

The finger moves at 50 mm/s peak and 1 Hz outside every lump
(:func:`palpsim.experiments.rendering.free_space`), on the preset and on variants that
each take one part away; prints the peak force, the resistance at 50 mm/s and the
inertial part per variant. Run: ``.venv/bin/python bench/free_space_parts.py``.
"""

from __future__ import annotations

from palpsim.experiments.rendering import free_space
from palpsim.params import preset


def variants():
    b = preset()
    return {
        "preset": b,
        "no friction (Coulomb, Stribeck)": b.replace(mechanics=b.mechanics.replace(
            coulomb_friction_n=0.0, stribeck_friction_n=0.0)),
        "no viscous b and no b_hat": b.replace(
            mechanics=b.mechanics.replace(viscous_damping_n_s_per_m=0.0),
            controller=b.controller.replace(damping_compensation_n_s_per_m=0.0)),
        "compensation filter 20 Hz (not 5)": b.replace(
            controller=b.controller.replace(velocity_filter_hz=20.0)),
        "Tq 5 ms (not 10)": b.replace(controller=b.controller.replace(q_time_constant_s=0.005)),
        "Tq 20 ms (not 10)": b.replace(controller=b.controller.replace(q_time_constant_s=0.02)),
    }


def main() -> None:
    v = variants()
    r = free_space(list(v.values()))
    print(f"{'variant':36s} {'peak (N)':>9s} {'resistance (N)':>15s} {'inertial (N)':>13s}")
    for j, name in enumerate(v):
        print(f"{name:36s} {r.peak_force_n[j]:9.3f} {r.resistance_n[j]:15.3f} "
              f"{r.inertial_n[j]:13.3f}")


if __name__ == "__main__":
    main()
