"""Object meshes: templates in several formats and units, repair (holes, winding, convex hull),
scenes with transforms, size checks, and the parametric primitives (closed, centred, flat)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hahoi_batch.perception.object_mesh import (
    PRIMITIVES,
    box_union,
    load_template,
    primitive_dims_from_extent,
    primitive_mesh,
)
from hahoi_batch.structures import ObjectMesh
from hahoi_batch.video import InputError


def _tm(mesh: ObjectMesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices.astype(np.float64), mesh.faces, process=False)


def _offset_box(extents, centre) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(centre))


@pytest.mark.parametrize("ext", ["obj", "ply", "glb", "stl", "off"])
def test_formats_round_trip_watertight_box(tmp_path, ext):
    path = tmp_path / f"box.{ext}"
    _offset_box([0.3, 0.2, 0.1], [1.0, 2.0, 3.0]).export(path)
    mesh, report = load_template(path, category="box", mass=2.5)
    assert report["watertight_input"] and report["repaired"] == "none"
    np.testing.assert_allclose(report["extent_m"], [0.3, 0.2, 0.1], atol=1e-6)
    assert report["volume_m3"] == pytest.approx(0.006, rel=1e-5)  # PLY/STL/GLB store float32
    assert mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int32
    assert mesh.vertices.shape[1] == 3 and mesh.faces.shape[1] == 3
    assert (mesh.category, mesh.mass, mesh.scale) == ("box", 2.5, 1.0)
    np.testing.assert_allclose(mesh.vertices.min(0), [-0.15, -0.1, -0.05], atol=1e-6)  # centred
    t = _tm(mesh)
    assert t.is_volume and len(t.vertices) == 8  # seams merged


def test_units_cm_mm_convert_and_implausible_size_suggests_unit(tmp_path):
    path = tmp_path / "cup_cm.obj"
    trimesh.creation.cylinder(radius=4.0, height=10.0, sections=32).export(path)  # centimetres
    mesh, report = load_template(path, unit="cm")
    assert max(report["extent_m"]) == pytest.approx(0.10, abs=1e-6)
    assert report["volume_m3"] == pytest.approx(_tm(mesh).volume, rel=1e-6)  # float32 vertices
    mm, report_mm = load_template(tmp_path / "cup_cm.obj", unit="mm")  # 10 mm: small but plausible
    assert max(report_mm["extent_m"]) == pytest.approx(0.010, abs=1e-7)
    big = tmp_path / "sofa_mm.ply"
    _offset_box([2000.0, 900.0, 800.0], [0, 0, 400]).export(big)  # millimetres read as metres
    with pytest.raises(InputError, match=r"sofa_mm\.ply.*object\.template_unit.*mm"):
        load_template(big)
    tiny = tmp_path / "tiny.ply"
    trimesh.creation.box(extents=[0.003, 0.002, 0.001]).export(tiny)
    with pytest.raises(InputError, match=r"tiny\.ply.*template_unit"):
        load_template(tiny)
    with pytest.raises(ValueError, match="unit"):
        load_template(path, unit="inch")
    with pytest.raises(ValueError, match="mass"):
        load_template(path, unit="cm", mass=-1.0)


def test_hole_is_filled_and_centre_of_mass_is_the_volume_centroid(tmp_path):
    # an L-shaped solid (volume centroid != vertex mean) without the top face of its upright arm
    v, f = box_union([(np.array([0.0, 0, 0]), np.array([0.4, 0.1, 0.1])),
                      (np.array([0.0, 0, 0.1]), np.array([0.1, 0.1, 0.3]))])
    solid = trimesh.Trimesh(v, f, process=False)
    top = np.flatnonzero(np.isclose(solid.triangles_center[:, 2], 0.3))
    assert len(top) == 2
    holed = trimesh.Trimesh(solid.vertices, np.delete(solid.faces, top, axis=0), process=False)
    assert not holed.is_watertight
    path = tmp_path / "holed.ply"
    holed.export(path)
    mesh, report = load_template(path)
    assert not report["watertight_input"] and report["repaired"] == "filled"
    assert report["volume_m3"] == pytest.approx(0.006, rel=1e-6)
    t = _tm(mesh)
    assert t.is_volume
    np.testing.assert_allclose(t.center_mass, 0.0, atol=1e-7)
    # volume centroid of the L: x = (0.004 * 0.2 + 0.002 * 0.05) / 0.006, z likewise
    np.testing.assert_allclose(mesh.vertices.min(0), [-0.15, -0.05, -0.1], atol=1e-6)

    # a non-planar, larger hole (a cylinder without its top cap): filled with a centroid fan
    cyl = trimesh.creation.cylinder(radius=0.05, height=0.2, sections=24)
    cap = np.flatnonzero(cyl.face_normals[:, 2] > 0.99)
    open_cyl = trimesh.Trimesh(cyl.vertices, np.delete(cyl.faces, cap, axis=0), process=False)
    open_cyl.export(tmp_path / "cup.obj")
    mesh, report = load_template(tmp_path / "cup.obj")
    assert report["repaired"] == "filled"
    assert report["volume_m3"] == pytest.approx(cyl.volume, rel=1e-6)


def test_inverted_winding_is_fixed(tmp_path):
    box = _offset_box([0.2, 0.2, 0.2], [0, 0, 0])
    inverted = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    assert inverted.volume < 0
    inverted.export(tmp_path / "inv.stl")
    mesh, report = load_template(tmp_path / "inv.stl")
    assert report["repaired"] == "none"
    assert _tm(mesh).volume == pytest.approx(0.008, rel=1e-6)


def test_unrepairable_mesh_becomes_convex_hull(tmp_path):
    # a closed box plus a fin triangle on one of its edges (an edge of 3 faces): hole filling
    # cannot close it, so the convex hull replaces it
    tet = trimesh.creation.box(extents=[0.1, 0.1, 0.1])
    fin = trimesh.Trimesh([[0.05, 0.05, 0.05], [0.05, -0.05, 0.05], [0.2, 0.0, 0.3]], [[0, 1, 2]])
    both = trimesh.Trimesh(np.concatenate([tet.vertices, fin.vertices]),
                           np.concatenate([tet.faces, fin.faces + 8]), process=False)
    both.export(tmp_path / "fin.ply")
    mesh, report = load_template(tmp_path / "fin.ply")
    assert report["repaired"] == "convex_hull"
    t = _tm(mesh)
    assert t.is_volume and t.is_convex
    assert report["volume_m3"] == pytest.approx(t.volume)
    assert max(report["extent_m"]) > 0.25


def test_scene_of_two_meshes_applies_transforms(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=[0.1, 0.1, 0.1]), node_name="a",
                       transform=trimesh.transformations.translation_matrix([0.5, 0, 0]))
    scene.add_geometry(trimesh.creation.box(extents=[0.1, 0.1, 0.1]), node_name="b",
                       transform=trimesh.transformations.translation_matrix([-0.5, 0, 0]))
    path = tmp_path / "two.glb"
    scene.export(path)
    mesh, report = load_template(path)
    assert report["repaired"] == "none" and report["watertight_input"]
    np.testing.assert_allclose(report["extent_m"], [1.1, 0.1, 0.1], atol=1e-6)
    assert report["volume_m3"] == pytest.approx(0.002, rel=1e-6)
    assert len(_tm(mesh).split(only_watertight=False)) == 2


def test_bad_template_files(tmp_path):
    with pytest.raises(InputError, match=r"nope\.obj.*not found"):
        load_template(tmp_path / "nope.obj")
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"not a mesh at all")
    with pytest.raises(InputError, match=r"garbage\.glb"):
        load_template(garbage)
    flat = tmp_path / "flat.ply"
    trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0.1, 0.1, 0]], [[0, 1, 2], [1, 3, 2]]).export(flat)
    with pytest.raises(InputError, match=r"flat\.ply.*flat"):
        load_template(flat)


@pytest.mark.parametrize("kind,dims,volume", [
    ("box", (0.4, 0.3, 0.2), 0.024),
    ("cylinder", (0.1, 0.3), np.pi * 0.01 * 0.3),
    ("chair", (0.45, 0.45, 0.45, 0.4), 0.45 * 0.45 * 0.045 + 0.45 * 0.04 * 0.4 + 4 * 0.04 * 0.04 * 0.405),
    ("table", (1.2, 0.8, 0.75), 1.2 * 0.8 * 0.04 + 4 * 0.05 * 0.05 * 0.71),
])
def test_primitives_closed_centred_flat(kind, dims, volume):
    mesh = primitive_mesh(kind, dims)
    assert mesh.category == kind and mesh.vertices.dtype == np.float32 and mesh.faces.dtype == np.int32
    t = _tm(mesh)
    assert t.is_volume and len(t.split(only_watertight=False)) == 1
    assert trimesh.Trimesh(t.vertices, t.faces).is_watertight  # still closed after vertex merging
    assert t.volume == pytest.approx(volume, rel=0.02 if kind == "cylinder" else 1e-6)
    np.testing.assert_allclose(t.center_mass, 0.0, atol=1e-6)
    lo, hi = t.bounds
    assert lo[2] < 0 < hi[2]
    bottom = np.isclose(t.vertices[:, 2], lo[2], atol=1e-7)
    assert bottom.sum() >= 3  # a flat base at z = lo[2]
    extent = hi - lo
    if kind in ("box", "table"):
        np.testing.assert_allclose(extent, dims, atol=1e-6)
    elif kind == "cylinder":
        np.testing.assert_allclose(extent, [0.2, 0.2, 0.3], atol=1e-6)
    else:
        np.testing.assert_allclose(extent, [0.45, 0.45, 0.85], atol=1e-6)
        assert np.mean(t.vertices[:, 1][t.vertices[:, 2] > hi[2] - 0.01]) > 0  # backrest at +y


def test_primitive_dims_validation_and_from_extent():
    with pytest.raises(ValueError, match="3 dims"):
        primitive_mesh("box", (1, 2))
    with pytest.raises(ValueError, match="positive"):
        primitive_mesh("cylinder", (0.1, -1))
    with pytest.raises(ValueError, match="unknown primitive"):
        primitive_mesh("sphere", (1,))
    for kind in PRIMITIVES:
        dims = primitive_dims_from_extent(kind, (0.5, 0.4, 0.9))
        lo, hi = _tm(primitive_mesh(kind, dims)).bounds
        np.testing.assert_allclose((hi - lo)[2], 0.9, atol=1e-6)
        if kind != "cylinder":
            np.testing.assert_allclose((hi - lo)[:2], [0.5, 0.4], atol=1e-6)
    with pytest.raises(ValueError, match="extent"):
        primitive_dims_from_extent("box", (1, 0, 1))


def test_box_union_of_overlapping_boxes_is_exact():
    boxes = [(np.array([0.0, 0, 0]), np.array([2.0, 1, 1])), (np.array([1.0, 0.5, 0.5]), np.array([3.0, 2, 2]))]
    v, f = box_union(boxes)
    t = trimesh.Trimesh(v, f, process=False)
    assert t.is_volume
    assert t.volume == pytest.approx(2 * 1 * 1 + 2 * 1.5 * 1.5 - 1 * 0.5 * 0.5)  # minus the overlap
