# SPDX-License-Identifier: Apache-2.0
"""
Issue #12 item 6 (core): dense scans modelled fast, with the results they always had.

The pinned sags were recorded with the core before its dense-scan speed-up (commit 25d9d69):
the speed-up changed no arithmetic (the same operations on the same values, in the same
order), so the results agree to the last bits; a change of method must update them knowingly.
"""

import numpy as np
from pegflex_model.catalogue import CATALOGUE
from pegflex_model.features import feature_vector
from pegflex_model.geometry import _inspect, _validate, analyse_mesh, slice_sections
from pegflex_model.pipeline import model_mesh
from pegflex_model.scans import dense, holed, noisy, one_sided, outer_surface
import pytest

#: Tip deflection [m] of every catalogue object (its own mesh, grasp depth and material).
CATALOGUE_SAGS = {
    'strip_40': 0.001425629374930132, 'strip_60': 0.009187522289226372,
    'strip_80': 0.029286567425548183, 'strip_50': 0.004063874506574902,
    'strip_70': 0.017572532689776658, 'strip_100': 0.0583691287528496,
    'strip_80_thick': 0.014520052650205435, 'strip_80_stiff': 0.024977944768655166,
    'strip_60_rigid': 0.000708355185362496, 'strip_80_tapered': 0.02248315583544049,
    'strip_80_notched': 0.03255292788080047, 'strip_80_holed': 0.02737119759620959,
}

#: Tip deflection [m] of scans of strip_60 (pegflex_model.scans: its outer surface remeshed
#: uniformly at ~50k faces; noise 0.5 mm, seed 0; from above; five 1 mm holes, seed 1), and the
#: section method. The scan is netgen's uniform surface mesh since (scans.dense; midpoint
#: subdivision's 54k faces before: dense and above 9.1875 mm, holes 9.1793 mm,
#: noisy 9.1578 mm). The noisy one is held by the other end since its centroid is taken
#: between its robust ends (the strip's two ends weigh the same: which one is heavier is the
#: noise's; 9.1444 mm before); its thickness from each face's pieces (geometry._step_fit)
#: since, 9.0545 mm with band medians; its ends from the end faces' vertices, its frame along
#: its faces' normals, its load and stiffness from one solid width in pieces
#: (geometry._station_levels), its noise from its faces' mesh edges since, 8.9847 mm before;
#: its faces' pieces with the modified BIC (3 log n) and its vertices counted by their
#: neighbour-averaged x (geometry._ring_mean) since, 9.1885 mm before (9.1956 mm while the
#: last piece's end lay an ulp below the span's, which left out the vertices whose
#: neighbour-averaged x was clipped to it)
SCAN_SAGS = {
    ('strip_60', 'dense'): (0.009187522289226369, 'slice'),
    ('strip_60', 'noisy'): (0.009188492153435096, 'robust'),
    ('strip_60', 'above'): (0.009187522289226369, 'slice_closed'),
    ('strip_60', 'holes'): (0.00917488182651781, 'slice_closed'),
}


def _mesh(name):
    mesh = CATALOGUE[name].mesh
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _dense(name):
    return dense(*outer_surface(*_mesh(name)))     # ~7 s the first time (then kept)


def _scan(name, kind):
    thick = _dense(name)
    return {'dense': lambda: thick, 'noisy': lambda: noisy(*thick, 0.0005, 0),
            'above': lambda: one_sided(*thick),
            'holes': lambda: holed(*thick, holes=5, radius=0.001, seed=1)}[kind]()


@pytest.mark.parametrize('name', sorted(CATALOGUE_SAGS))
def test_the_catalogue_objects_sag_as_before(name):
    obj = CATALOGUE[name]
    result = model_mesh(*_mesh(name), obj.material, obj.grasp_depth)
    assert result.solution.tip_deflection == pytest.approx(CATALOGUE_SAGS[name], rel=1e-12)


@pytest.mark.parametrize('name, kind', [('strip_60', 'dense'), ('strip_60', 'noisy'),
                                        ('strip_60', 'above'), ('strip_60', 'holes')])
def test_dense_scans_sag_as_before_and_as_the_coarse_mesh(name, kind):
    obj = CATALOGUE[name]
    v, f = _scan(name, kind)
    assert 45000 <= _dense(name)[1].shape[0] <= 55000
    assert f.shape[0] >= 25000          # from above: the top and the walls' upper parts
    result = model_mesh(v, f, obj.material, obj.grasp_depth)
    sag, method = SCAN_SAGS[(name, kind)]
    assert result.geometry.quality.method == method
    assert result.solution.tip_deflection == pytest.approx(sag, rel=1e-9)
    coarse = model_mesh(*_mesh(name), obj.material, obj.grasp_depth)
    goal = {'dense': 1e-9, 'above': 1e-9, 'holes': 0.02, 'noisy': 0.05}[kind]  # item 3's
    assert abs(result.solution.tip_deflection / coarse.solution.tip_deflection - 1.0) < goal
    if kind in ('dense', 'above'):
        assert np.allclose(feature_vector(result), feature_vector(coarse), rtol=0, atol=1e-12)


def _trimesh_inspect(v, f, normals):
    import trimesh
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False, validate=False,
                           face_normals=normals / np.linalg.norm(normals, axis=1,
                                                                 keepdims=True))
    mask = np.zeros(f.size, dtype=bool)
    mask[trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)] = True
    return mask.reshape(-1, 3), float(np.degrees(np.median(mesh.face_adjacency_angles)))


@pytest.mark.parametrize('kind', ['dense', 'noisy', 'above', 'holes'])
def test_open_edges_and_face_angles_are_trimesh_s(kind):
    v, f, normals = _validate(*_scan('strip_60', kind))
    mask, angle = _inspect(v, f, normals)
    expected_mask, expected_angle = _trimesh_inspect(v, f, normals)
    assert np.array_equal(mask, expected_mask)
    assert angle == expected_angle
    assert (kind in ('above', 'holes')) == bool(mask.any())


def test_slices_are_trimesh_s_cross_sections():
    import trimesh
    v, f = _scan('strip_60', 'noisy')
    geometry = analyse_mesh(v, f, 0.0068)
    local = geometry.to_gripper(v)
    stations = np.linspace(0.0, geometry.free_length, 9)[1:-1]
    cut = slice_sections(local, f, stations)
    mesh = trimesh.Trimesh(vertices=local, faces=f, process=False)
    for k, x in enumerate(stations):
        lines = trimesh.intersections.mesh_plane(mesh, [1.0, 0.0, 0.0], [x, 0.0, 0.0])
        assert cut['segments'][0].tolist().count(k) == lines.shape[0]
        ys, zs = lines[:, :, 1], lines[:, :, 2]
        assert cut['ymin'][k] == pytest.approx(ys.min(), abs=1e-12)
        assert cut['zmax'][k] == pytest.approx(zs.max(), abs=1e-12)
