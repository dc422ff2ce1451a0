"""The tissue query of a mesh lump (docs/depth.md, "Mesh lumps"): time per query of the
compiled reaction force for a generated 5120-triangle lobulated lump (through its
signed-distance grid), the same for a sphere, and trimesh's exact query of the mesh for
one point (the fastest equivalent call of the alternative: ProximityQuery.signed_distance
on a one-point array, its tree built beforehand). Each call is timed one by one from
Python (perf_counter_ns around the call: the dispatch is included, so the compiled
numbers are upper bounds of what the tick spends). Target: p99 <= 20 us.

Run: ``.venv/bin/python bench/mesh_query.py``.
"""

from __future__ import annotations

import time

import numpy as np

from palpsim.tissue import Lump, Sphere, Tissue
from palpsim.tissue.kernel import reaction_force
from palpsim.tissue.mesh import MeshLump


def _times_us(fn, points, repeat=3):
    out = []
    for _ in range(repeat):
        for p in points:
            t0 = time.perf_counter_ns()
            fn(p)
            out.append((time.perf_counter_ns() - t0) / 1e3)
    return np.array(out)


def main() -> None:
    import trimesh

    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.012, 0.012, size=(4000, 3))
    shape = MeshLump((0.0, 0.0, 0.0), generate="lobulated", radius_m=0.0075, seed=3)
    out = np.zeros(3)
    rows = []
    for name, tissue in (("mesh lump via grid (compiled)", Tissue((Lump(shape, 2000.0),))),
                         ("sphere (compiled)", Tissue((Lump(Sphere((0, 0, 0), 0.0075),
                                                            2000.0),)))):
        lumps, regions = tissue.pack()
        reaction_force(lumps, regions, 0.0, 0.0, 0.0, out)  # compile
        rows.append((name, _times_us(
            lambda p, lu=lumps, re=regions: reaction_force(lu, re, p[0], p[1], p[2], out),
            pts)))
    q = trimesh.proximity.ProximityQuery(shape.mesh)
    q.signed_distance(pts[:2])
    rows.append(("trimesh exact, one point", _times_us(lambda p: q.signed_distance(p[None]),
                                                       pts[:300], repeat=1)))
    print(f"mesh: {shape.n_triangles} triangles, grid {shape._values.shape[0]}^3, "
          f"spacing {shape._h * 1e3:.2f} mm")
    print(f"{'query':34s} {'p50 (us)':>9s} {'p99 (us)':>9s} {'max (us)':>9s}")
    for name, t in rows:
        print(f"{name:34s} {np.percentile(t, 50):9.2f} {np.percentile(t, 99):9.2f} "
              f"{t.max():9.1f}")


if __name__ == "__main__":
    main()
