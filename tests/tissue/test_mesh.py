"""Mesh lumps: generated and loaded meshes, the signed-distance grid against trimesh's
exact distance, the compiled query against the reference path, cases and the loop."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from palpsim.cli import main
from palpsim.params import ParameterError, preset
from palpsim.tissue import Lump, Tissue, dumps_tissue
from palpsim.tissue.kernel import penetration_depth, reaction_force
from palpsim.tissue.mesh import MeshLump, generate_lump
from palpsim.tissue.model import load_tissue


@pytest.fixture(scope="module")
def lobulated():
    return MeshLump((0.0, 0.0, 0.0), generate="lobulated", radius_m=0.0075, seed=3)


def test_generated_lumps_are_closed_seeded_and_about_5000_triangles():
    for kind in ("lobulated", "spiculated"):
        a, b = generate_lump(kind, 0.0075, 7), generate_lump(kind, 0.0075, 7)
        assert a.is_watertight and len(a.faces) == 5120
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert not np.array_equal(a.vertices, generate_lump(kind, 0.0075, 8).vertices)
    with pytest.raises(ParameterError, match="unknown kind"):
        generate_lump("cubic", 0.0075, 1)


def test_grid_distance_against_trimesh_exact(lobulated):
    """Trilinear interpolation of a distance function errs by at most half a cell
    diagonal (near its kinks, the medial axis); where it is smooth, far less."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.010, 0.010, size=(1000, 3))
    exact = -trimesh.proximity.signed_distance(lobulated.mesh, pts)
    grid = np.array([lobulated.closest(p)[0] for p in pts])
    h = lobulated._h
    assert np.max(np.abs(grid - exact)) <= math.sqrt(3) / 2 * h
    assert np.median(np.abs(grid - exact)) < 0.05 * h


def test_compiled_query_matches_the_reference_path(lobulated):
    lumps, regions = Tissue((Lump(lobulated, 2000.0, 300.0),)).pack()
    rng = np.random.default_rng(1)
    out = np.zeros(3)
    for p in rng.uniform(-0.009, 0.009, size=(300, 3)):
        sd, q, n = lobulated.closest(p)
        assert -penetration_depth(lumps, regions, *p) == pytest.approx(min(sd, 0.0),
                                                                       abs=1e-12)
        reaction_force(lumps, regions, *p, out)
        if sd < 0:  # inside: Kn times the depth along the outward normal (Eq. 5, dl = n|sd|)
            np.testing.assert_allclose(out, 2000.0 * -sd * n, atol=2000.0 * 2e-6)
        else:
            assert np.all(out == 0.0)


def test_far_outside_the_grid_no_force(lobulated):
    lumps, regions = Tissue((Lump(lobulated, 2000.0),)).pack()
    out = np.ones(3)
    reaction_force(lumps, regions, 0.02, 0.0, 0.0, out)
    assert np.all(out == 0.0)


def test_a_mesh_file_case_round_trips(tmp_path):
    stl = tmp_path / "lump.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=8.0).export(stl)  # millimetres
    case = tmp_path / "case.toml"
    case.write_text(f'''[[lumps]]
shape = "mesh"
center_m = [0.005, 0.0]
file = "{stl}"
scale = 0.001
normal_stiffness_n_per_m = 1500.0
''')
    t = load_tissue(case)
    shape = t.lumps[0].shape
    assert shape.mesh.bounds[1][0] == pytest.approx(0.013, abs=1e-4)
    # a sphere of 8 mm (1280 flat faces): 4 mm off its centre, 4 mm deep
    assert shape.signed_distance_m((0.009, 0.0, 0.0)) == pytest.approx(-0.004, abs=5e-5)
    assert load_tissue(case.write_text(dumps_tissue(t)) and case) == t


def test_bad_mesh_inputs_are_one_line_errors(tmp_path):
    with pytest.raises(ParameterError, match="no such file"):
        MeshLump((0, 0), file=str(tmp_path / "missing.stl"))
    opened = trimesh.creation.icosphere(subdivisions=2)
    opened.update_faces(np.arange(len(opened.faces) - 3))
    opened.export(tmp_path / "open.stl")
    with pytest.raises(ParameterError, match="not a closed surface"):
        MeshLump((0, 0), file=str(tmp_path / "open.stl"))
    with pytest.raises(ParameterError, match="either file or generate"):
        MeshLump((0, 0))


def test_rt_check_renders_a_mesh_case(tmp_path, capsys, lobulated):
    # the fixture's lump (seed 3): its grid is cached, the run does not build it again
    case = tmp_path / "mesh.toml"
    case.write_text('''[[lumps]]
shape = "mesh"
center_m = [0.0, 0.0]
generate = "lobulated"
seed = 3
normal_stiffness_n_per_m = 2000.0
''')
    assert main(["rt-check", "--rate", "1000", "--duration", "0.3", "--case", str(case),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["ticks"] > 200 and res["stop_reason"] == "completed" and res["fault"] is None


def test_a_trace_over_a_mesh_lump_rides_its_surface(lobulated):
    from palpsim.operator import trace_circle
    from palpsim.simulate.run import simulate

    t = Tissue((Lump(lobulated, 2000.0),))
    r = simulate(preset(), 4.0, operator=trace_circle((0.0, 0.0), 0.005, 2.0), tissue=t,
                 seed=1)
    lumps, regions = t.pack()
    x = r.channels["position_m"]
    depth = np.array([penetration_depth(lumps, regions, p[0], p[1], 0.0) for p in x])
    assert np.all(np.isfinite(x))
    assert 0.5e-3 < depth[-200:].max() < 4e-3  # pressed on the surface, not through it
