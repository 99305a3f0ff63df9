"""SoftRobots semantics of cables and markers: points outside the body, ``hasPullPoint``,
fixed nodes by box and by index (mesh/locate.py, fem/cables.py, stages/mesh_stage.py).

SOFA's rule is transcribed here independently, from ``BarycentricMapperMeshTopology::init``:
every tetrahedron scores ``max(−v0, −v1, −v2, v0 + v1 + v2 − 1)`` with ``v`` the point's
local coordinates in it, a positive score is replaced by the squared distance to the
element's centroid, and the lowest score (the first on a tie) wins, with ``v`` unclipped.
"""

from __future__ import annotations

import numpy as np
import pytest

from softtrack_cli.errors import InputError
from softtrack_cli.fem.cables import attach_cable, cable_length, cable_matrix, cable_row
from softtrack_cli.fem.elasticity import free_dofs_from_fixed_nodes
from softtrack_cli.mesh.box import box_mesh
from softtrack_cli.mesh.locate import AttachmentError, attach_points, point_triangle_distance
from softtrack_cli.mesh.types import BodyMesh, Cable

from test_cli import assert_clean_failure, beam_config, run_cli

MM = 1e-3


def sofa_mesh_topology_rule(nodes: np.ndarray, tets: np.ndarray, p: np.ndarray) -> tuple[int, np.ndarray]:
    """Element and barycentric coordinates (β0..β3) SOFA's BarycentricMapping gives ``p``."""
    best, index, coefs = 1e10, -1, None
    for t, element in enumerate(tets):
        x = nodes[element]
        base = np.linalg.inv(np.column_stack([x[1] - x[0], x[2] - x[0], x[3] - x[0]]))
        v = base @ (p - x[0])
        d = max(-v[0], -v[1], -v[2], v.sum() - 1.0)
        if d > 0:
            d = float(((p - x.mean(axis=0)) ** 2).sum())
        if d < best:
            best, index, coefs = d, t, v
    return index, np.r_[1.0 - coefs.sum(), coefs]


@pytest.fixture(scope="module")
def cube():
    nodes, tets = box_mesh(10 * MM, 10 * MM, 10 * MM, 3, 3, 3)
    return nodes, tets


def outside_points() -> np.ndarray:
    """1 mm outside each face of the 10 mm cube, beside an edge and a corner, and inside."""
    c = 5 * MM
    return np.array([
        [c, c, 11 * MM], [c, c, -1 * MM], [11 * MM, c, c], [-1 * MM, 3 * MM, 7 * MM],
        [c, 11 * MM, 2 * MM], [7 * MM, -1 * MM, 4 * MM],
        [11 * MM, 11 * MM, c],  # beside an edge
        [-1 * MM, -1 * MM, -1 * MM],  # beside a corner
        [3.3 * MM, 6.1 * MM, 2.2 * MM],  # inside
    ])


def test_point_1mm_outside_a_cube_gets_sofas_element_and_extrapolated_coordinates(cube):
    nodes, tets = cube
    pts = outside_points()
    att = attach_points(nodes, tets, pts, tolerance=5 * MM)
    for i, p in enumerate(pts):
        tet, beta = sofa_mesh_topology_rule(nodes, tets, p)
        assert att.tet_index[i] == tet, i
        np.testing.assert_allclose(att.barycentric[i], beta, atol=1e-12)
    # extrapolation still reproduces the point, and the coordinates still sum to 1
    np.testing.assert_allclose(np.einsum("ki,kij->kj", att.barycentric, nodes[tets[att.tet_index]]), pts, atol=1e-15)
    np.testing.assert_allclose(att.barycentric.sum(axis=1), 1.0, atol=1e-14)
    assert (att.barycentric[:-1].min(axis=1) < -1e-3).all()  # the outside ones are extrapolated
    # distance to the body: 1 mm from a face, √2 mm from an edge, √3 mm from a corner
    np.testing.assert_allclose(att.distance, [MM] * 6 + [np.sqrt(2) * MM, np.sqrt(3) * MM, 0.0], atol=1e-15)
    assert att.inside.tolist() == [False] * 8 + [True]


def test_beyond_the_tolerance_a_point_is_refused_with_its_distance(cube):
    nodes, tets = cube
    pts = np.array([[5 * MM, 5 * MM, 5 * MM], [5 * MM, 5 * MM, 11 * MM]])
    with pytest.raises(AttachmentError, match=r"cable 'c' point 1 at \(0.005, 0.005, 0.011\) m is 1 mm outside "
                       r"the body, beyond the attachment tolerance 0.5 mm") as info:
        attach_points(nodes, tets, pts, tolerance=0.5 * MM, label="cable 'c' point")
    assert info.value.index == 1 and info.value.distance == pytest.approx(MM, abs=1e-15)
    # the default tolerance is one edge of the nearest element (3.33 mm cells, 5.77 mm diagonal)
    assert attach_points(nodes, tets, pts).distance[1] == pytest.approx(MM)
    with pytest.raises(AttachmentError, match=r"point 0 at .* is 20 mm outside .* 5.77 mm \(1 × the longest edge"):
        attach_points(nodes, tets, [[5 * MM, 5 * MM, 30 * MM]])


def test_point_triangle_distance_against_dense_sampling():
    rng = np.random.default_rng(7)
    a, b, c = rng.standard_normal((3, 3))
    u, v = np.meshgrid(np.linspace(0, 1, 401), np.linspace(0, 1, 401))
    keep = u + v <= 1
    samples = a + u[keep][:, None] * (b - a) + v[keep][:, None] * (c - a)
    spacing = max(np.linalg.norm(b - a), np.linalg.norm(c - a)) / 400
    pts = 2.0 * rng.standard_normal((200, 3))
    exact = point_triangle_distance(pts, *(np.tile(x, (200, 1)) for x in (a, b, c)))
    sampled = np.array([np.linalg.norm(samples - p, axis=1).min() for p in pts])
    assert np.all(exact <= sampled + 1e-12)  # never above a point of the triangle
    assert np.all(sampled - exact <= spacing)  # and within the sampling resolution of it


def test_cable_without_pull_point_is_attached_from_its_first_point(cube):
    """hasPullPoint=false: the first point moves with the body; H = −∂L/∂q includes it."""
    nodes, tets = cube
    pts = np.array([[2 * MM, 2 * MM, 0.5 * MM], [5 * MM, 4 * MM, 5 * MM], [8 * MM, 6 * MM, 10.8 * MM]])  # last one outside
    rows = {}
    for has_pull_point in (True, False):
        cable = attach_cable(nodes, tets, Cable("c", pts, has_pull_point), tolerance=2 * MM)
        assert cable.tet_index.size == (2 if has_pull_point else 3)
        row = cable_row(tets, cable, len(nodes)).toarray().ravel()
        eps = 1e-8
        grad = np.empty(row.size)
        for i in range(row.size):
            dq = np.zeros(row.size)
            dq[i] = eps
            grad[i] = (cable_length(nodes, tets, cable, dq) - cable_length(nodes, tets, cable, -dq)) / (2 * eps)
        np.testing.assert_allclose(row, -grad, atol=1e-7)
        rows[has_pull_point] = row
    # the only difference: the first point's own term, +t_0 spread on its element by β
    first = attach_points(nodes, tets, pts[:1])
    t0 = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    expected = np.zeros(rows[True].size)
    for node, beta in zip(tets[first.tet_index[0]], first.barycentric[0]):
        expected[3 * node : 3 * node + 3] += beta * t0
    np.testing.assert_allclose(rows[False] - rows[True], expected, atol=1e-15)


def test_rigid_translation_leaves_a_cable_without_pull_point_unchanged(cube):
    """A cable entirely on the body does not change length when the body translates; one
    pulled from a fixed point does."""
    nodes, tets = cube
    pts = np.array([[2 * MM, 2 * MM, 2 * MM], [5 * MM, 4 * MM, 5 * MM], [8 * MM, 6 * MM, 10.5 * MM]])
    fixed = np.flatnonzero(np.isclose(nodes[:, 2], 10 * MM))  # unused: H on all DOFs
    t = np.tile([0.0, 0.0, 1.0], len(nodes))
    t0 = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    for has_pull_point, shortening in ((False, 0.0), (True, -t0[2])):
        body = BodyMesh(nodes, tets, fixed, (Cable("c", pts, has_pull_point),), ())
        H, _, _ = cable_matrix(body, np.arange(3 * len(nodes)))
        assert float((H @ t)[0]) == pytest.approx(shortening, abs=1e-14)


def test_cli_attaches_cable_points_outside_the_body_and_refuses_them_beyond_tolerance(tmp_path, capsys):
    # the beam is 10 mm × 10 mm; the cable runs 1.5 mm outside its +y face
    outside = [[0.0, 0.0115, 0.005], [0.03, 0.0115, 0.005], [0.06, 0.0115, 0.005], [0.09, 0.0115, 0.005]]
    config = beam_config(tmp_path, **{"mesh.cables": [{"name": "cable1", "points": outside}],
                                      "assemble.measured": ["tip", "cable1"], "assemble.tracked": ["tip.y"]})
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "mesh", str(config), "--out", str(out))
    assert code == 0, err
    assert "cable 'cable1': 3 of 3 points outside the body, 1.5 to 1.5 mm" in stdout
    from softtrack_cli.artifacts import open_artifact

    art = open_artifact(out / "mesh.h5", "mesh")
    np.testing.assert_allclose(art.read("attachment/cables/cable1/distance"), 1.5e-3, atol=1e-15)
    code, _, err = run_cli(capsys, "assemble", str(config), "--out", str(out), "-q")
    assert code == 0, err

    config = beam_config(tmp_path, **{"mesh.cables": [{"name": "cable1", "points": outside}], "mesh.attach_tolerance": 0.001})
    out2 = tmp_path / "out2"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out2))
    assert_clean_failure(code, err, out2, r"\[mesh -> cables\[0\] -> points\[1\]\] cable 'cable1' point 1 at "
                                          r"\(0.03, 0.0115, 0.005\) m is 1.5 mm outside the body, beyond the attachment "
                                          r"tolerance 1 mm")
    assert not (out2 / "mesh.h5").exists()


def test_marker_outside_the_body_is_attached_like_sofas_effector(tmp_path, capsys):
    config = beam_config(tmp_path, **{"mesh.markers": [{"name": "tip", "point": [0.101, 0.005, 0.005]}]})
    out = tmp_path / "out"
    code, stdout, err = run_cli(capsys, "mesh", str(config), "--out", str(out))
    assert code == 0, err
    assert "marker 'tip': 1 of 1 points outside the body, 1 to 1 mm" in stdout


def _write_vtu(path, nodes, tets):
    import meshio

    meshio.write(str(path), meshio.Mesh(nodes, [("tetra", tets)]))


def test_fixed_indices_count_the_files_points_as_sofa_does(tmp_path, capsys):
    """A file whose first point is used by no tetrahedron: SOFA's index k is the file's
    point k; the importer drops point 0, and the selector still picks the same point."""
    from softtrack_cli.artifacts import open_artifact

    nodes, tets = box_mesh(0.1, 0.01, 0.01, 10, 2, 2)
    stray = np.array([[0.5, 0.5, 0.5]])
    file_nodes = np.vstack([stray, nodes])
    _write_vtu(tmp_path / "beam.vtu", file_nodes, tets + 1)
    base = np.flatnonzero(np.isclose(file_nodes[:, 0], 0.0))  # file numbering
    common = {
        "mesh.source": "import", "mesh.import": {"path": "beam.vtu"},
        "mesh.cables": [{"name": "cable1", "points": [[0.0, 0.005, 0.005], [0.05, 0.005, 0.005]]}],
        "mesh.markers": [{"name": "tip", "point": [0.09, 0.005, 0.005]}],
        "assemble.measured": ["tip", "cable1"], "assemble.tracked": ["tip.y"],
    }
    config = beam_config(tmp_path, **common, **{"mesh.fixed": [{"nodes": base.tolist()}]})
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out), "-q")
    assert code == 0, err
    art = open_artifact(out / "mesh.h5", "mesh")
    fixed_xyz = art.read("nodes")[art.read("fixed_nodes")]
    np.testing.assert_array_equal(np.sort(fixed_xyz, axis=0), np.sort(file_nodes[base], axis=0))

    config = beam_config(tmp_path, **common, **{"mesh.fixed": [{"nodes": [0, 1]}]})
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(tmp_path / "o2"))
    assert_clean_failure(code, err, tmp_path / "o2", r"\[mesh -> fixed\[0\]\] node 0 of the mesh file belongs to no tetrahedron")


def test_box_includes_nodes_on_its_faces_as_boxroi_does(tmp_path, capsys):
    """BoxROI keeps p with min ≤ p ≤ max: a box whose face is the node layer x = 0.02 m
    takes that layer, with a tolerance far below the node spacing."""
    from softtrack_cli.artifacts import open_artifact

    config = beam_config(tmp_path, **{"mesh.fixed": [{"box": [[-0.01, -0.01, -0.01], [0.02, 0.02, 0.02]], "tolerance": 1e-12}]})
    out = tmp_path / "out"
    code, _, err = run_cli(capsys, "mesh", str(config), "--out", str(out), "-q")
    assert code == 0, err
    art = open_artifact(out / "mesh.h5", "mesh")
    x = art.read("nodes")[:, 0]
    expected = np.flatnonzero(x <= 0.02 + 1e-15)
    np.testing.assert_array_equal(art.read("fixed_nodes"), expected)
    assert np.isclose(x[expected], 0.02).sum() == 9  # the face layer (3 × 3 nodes) is in


def test_locate_points_still_refuses_points_outside(cube):
    """The strict locator (inside only) is unchanged; attachment is a separate rule."""
    from softtrack_cli.mesh.locate import locate_points

    nodes, tets = cube
    with pytest.raises(InputError, match="outside the body"):
        locate_points(nodes, tets, [[5 * MM, 5 * MM, 11 * MM]])
