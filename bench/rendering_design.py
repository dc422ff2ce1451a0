"""The linear numbers behind the rendering's design values (docs/parameters.md,
docs/rendering.md): the design rule at each rate and the linear limit against the
contact-velocity filter. Run: ``.venv/bin/python bench/rendering_design.py``."""

from __future__ import annotations

from palpsim.analysis.rendering import at_period, design_rendering, with_method
from palpsim.analysis.stability import linear_stiffness_limit
from palpsim.params import preset


def main() -> None:
    base = preset()
    for period in (0.005, 0.001):
        rd = design_rendering(at_period(base, period))
        print(f"{period * 1e3:g} ms: design rule B_c = {rd.contact_damping_n_s_per_m:g} N s/m, "
              f"kc = {rd.coupling_stiffness_n_per_m / 1e3:.3g} N/mm")
    for period, b in ((0.005, 50.0), (0.001, 100.0)):
        lims = []
        for f in (60.0, 100.0, 200.0):
            cfg = with_method(at_period(base, period), "damped", contact_damping_n_s_per_m=b,
                              velocity_filter_hz=f)
            lims.append(f"{f:g} Hz: {linear_stiffness_limit(cfg) / 1e3:.2f}")
        print(f"{period * 1e3:g} ms, B_c = {b:g} N s/m, linear limit (N/mm) by v_r filter: "
              + ", ".join(lims))
    kv = with_method(base, "damped", contact_damping_n_s_per_m=100.0)
    print(f"5 ms, all of Kv kept (100 N s/m): linear limit "
          f"{linear_stiffness_limit(kv) / 1e3:.2f} N/mm")


if __name__ == "__main__":
    main()
