"""usdmat.export.geometry: preview meshes with consistent UVs, normals and real-world texel size."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import assert_close

from usdmat.errors import InputError
from usdmat.export import geometry

SIZE = (0.04, 0.03)  # a 4 x 3 cm scan


@pytest.fixture(scope="module", params=geometry.SHAPES)
def mesh(request):
    return geometry.build_preview(request.param, SIZE)


def test_arrays_are_consistent(mesh):
    v = len(mesh.vertices)
    assert mesh.vertices.shape == (v, 3) and mesh.uv.shape == (v, 2) and mesh.normals.shape == (v, 3)
    assert mesh.faces.min() == 0 and mesh.faces.max() == v - 1
    assert_close(np.linalg.norm(mesh.normals, axis=1), 1.0)
    assert mesh.uv.min() >= 0.0 and mesh.uv.max() <= 1.0
    assert_close(mesh.uv.min(axis=0), (0.0, 0.0))
    assert_close(mesh.uv.max(axis=0), (1.0, 1.0))
    assert mesh.extent[0, 1] >= -1e-9, "stands on the ground (y >= 0)"


def test_faces_front_and_uv_orientation_agree(mesh):
    """Counter-clockwise in UV seen from the front: the tangent frame is right-handed, so normal maps read right."""
    p = mesh.vertices[mesh.faces]
    t = mesh.uv[mesh.faces]
    face_normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    uv_area = ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
               - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0]))
    assert (uv_area > 0).all()
    assert (np.einsum("ij,ij->i", face_normal, mesh.normals[mesh.faces[:, 0]]) > 0).all()
    assert (np.linalg.norm(face_normal, axis=1) > 0).all(), "no degenerate triangles"


def test_texel_keeps_its_real_size(mesh):
    """Metres per UV unit measured on the mesh agree with uv_extent (within 2 %: folds and poles stretch a little)."""
    p = mesh.vertices[mesh.faces]
    t = mesh.uv[mesh.faces]
    area_3d = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    area_uv = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                           - (t[:, 1, 1] - t[:, 0, 1]) * (t[:, 2, 0] - t[:, 0, 0])).sum()
    su, sv = mesh.uv_extent
    if mesh.name == "sphere":
        # A lat-long map squeezes u toward the poles: the sphere's area is 4 pi r^2, not (2 pi r)(pi r).
        assert area_3d == pytest.approx(su * sv * 2 / np.pi, rel=0.02)
    else:
        assert area_3d == pytest.approx(area_uv * su * sv, rel=0.02)
    scale = geometry.st_scale(mesh, SIZE)
    assert_close(scale, (su / SIZE[0], sv / SIZE[1]))


def test_plane_is_the_scan_at_physical_size():
    plane = geometry.plane(*SIZE)
    assert_close(plane.extent[1] - plane.extent[0], (*SIZE, 0.0))
    assert_close(geometry.st_scale(plane, SIZE), (1.0, 1.0))
    # Texture +X is world +X and +Y is world +Y, facing +Z.
    order = np.lexsort((plane.uv[:, 0], plane.uv[:, 1]))
    assert_close(plane.vertices[order][:, :2] - plane.vertices[order][0, :2],
                 [[0, 0], [SIZE[0], 0], [0, SIZE[1]], [SIZE[0], SIZE[1]]])
    assert_close(plane.normals, np.tile([0.0, 0.0, 1.0], (4, 1)))


def test_meshes_are_deterministic():
    a, b = geometry.draped_cloth(), geometry.draped_cloth()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.uv, b.uv)


def test_unknown_shape_and_bad_size():
    with pytest.raises(InputError, match="teapot.*plane, sphere, cloth, roll"):
        geometry.build_preview("teapot", SIZE)
    with pytest.raises(InputError, match="positive"):
        geometry.plane(0.0, 1.0)
