# SPDX-License-Identifier: Apache-2.0
"""Scans as scanners make them (issue #12 items 3, 4): noisy, one-sided, holed; non-strips."""

import numpy as np
from pegflex_model.catalogue import _boxes, CATALOGUE, make_notched_mesh
from pegflex_model.geometry import _pooled_levels, _ring_mean, analyse_mesh, NotAStrip, \
    SizeBounds
from pegflex_model.pipeline import model_mesh
from pegflex_model.scans import dense, holed, noisy, non_strips, one_sided, outer_surface
import pytest


def _sag(v, f, name):
    obj = CATALOGUE[name]
    result = model_mesh(v, f, obj.material, obj.grasp_depth)
    return result.solution.tip_deflection, result.geometry


def _clean(name):
    mesh = CATALOGUE[name].mesh
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.mark.parametrize('name, goal', [
    ('strip_40', 0.05), ('strip_60', 0.05), ('strip_80', 0.05),  # the paper's strips
    # varying sections: within the goal on the 280 draws of docs/benchmarks/scans.md, on all
    # but 2 of 400 of the notched mesh (scans_notched.md)
    ('strip_80_tapered', 0.05), ('strip_80_holed', 0.05), ('strip_80_notched', 0.05)])
@pytest.mark.parametrize('seed', [0, 1])
def test_a_dense_scan_with_half_a_millimetre_of_noise_sags_within_the_goal(name, goal, seed):
    reference, clean = _sag(*_clean(name), name)
    scan = noisy(*dense(*outer_surface(*_clean(name))), 0.0005, seed)
    assert 15000 <= scan[1].shape[0] <= 70000
    value, geometry = _sag(*scan, name)
    assert abs(value / reference - 1.0) < goal
    quality = geometry.quality
    assert quality.method == 'robust' and quality.watertight
    assert quality.noise == pytest.approx(0.0005, rel=0.05)   # 0.3 with the faces' spread
    # the length is the part's, not its outermost noisy vertices' (57.9 mm for 55 before)
    assert abs(geometry.length - clean.length) < 0.0005
    assert np.ptp(scan[0] @ geometry.rotation[0]) > clean.length + 0.002
    assert geometry.thickness == pytest.approx(clean.thickness, rel=0.1)


def test_vertices_no_triangle_uses_do_not_count():
    # a scan from above whose underside was cut out keeps the underside's vertices (as
    # scans.one_sided makes it, and an OBJ or PLY may): they are no surface that was seen. Add
    # stray ones too, 10 mm below and beyond an end: every method models the mesh as without them
    thick = dense(*outer_surface(*_clean('strip_60')))
    v, f = noisy(*one_sided(*thick), 0.0005, 3)
    used = np.unique(f)
    stray = np.array([[0.0, 0.0, -0.01], [0.08, 0.0, 0.0]]) + v.mean(axis=0)
    for mesh in ((v, f), _clean('strip_60')):
        vv, ff = mesh
        lean = np.unique(ff)
        remap = np.zeros(vv.shape[0], dtype=np.int64)
        remap[lean] = np.arange(lean.size)
        want, want_geometry = _sag(vv[lean], remap[ff], 'strip_60')
        got, geometry = _sag(np.vstack([vv, stray]), ff, 'strip_60')
        assert got == want and geometry.length == want_geometry.length
        assert geometry.quality.method == want_geometry.quality.method
    assert used.size < v.shape[0]              # the cut-out underside's vertices were there


@pytest.mark.parametrize('kind', ['clean', 'noisy', 'above'])
def test_a_triangle_soup_is_modelled_as_its_merged_mesh(kind):
    # every face its own three vertices, as an STL read without merging gives it: its copies
    # are merged, so it is as closed as the mesh (the noisy soup was refused as filling 27 % of
    # its box, a clean one called open by 148572 edges)
    thick = dense(*outer_surface(*_clean('strip_60')))
    v, f = {'clean': lambda: thick, 'noisy': lambda: noisy(*thick, 0.0005, 0),
            'above': lambda: one_sided(*thick)}[kind]()
    soup = v[f].reshape(-1, 3), np.arange(f.size).reshape(-1, 3)
    want, want_geometry = _sag(v, f, 'strip_60')
    got, geometry = _sag(*soup, 'strip_60')
    assert got == pytest.approx(want, rel=1e-9)
    assert geometry.quality.method == want_geometry.quality.method
    assert geometry.quality.watertight == want_geometry.quality.watertight == (kind != 'above')


@pytest.mark.parametrize('seed', [18, 20, 32, 35])
def test_a_noisy_scan_is_held_by_the_same_heavier_end_as_the_clean_mesh(seed):
    # pegflex_lab's notched_60 (tools/make_meshes.py): its centroid lies 0.29 mm past the
    # middle, towards the unnotched end. Seed 18 was held by the notched end (+30 % sag) with
    # the noise spikes beyond the robust ends in its centroid; 20, 32 and 35 were after that,
    # the robust ends' midpoint off by 0.1-0.2 mm: the halves' volumes decide now
    mesh = make_notched_mesh(0.060, 0.015, 0.002, 0.030, 0.008, 0.001)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    reference, clean = _sag(v, f, 'strip_60')
    value, geometry = _sag(*noisy(*dense(*outer_surface(v, f)), 0.0005, seed), 'strip_60')
    assert geometry.quality.method == 'robust'
    assert float(geometry.rotation[0] @ clean.rotation[0]) > 0.99  # x: held end to tip
    assert abs(value / reference - 1.0) < 0.10


@pytest.mark.parametrize('seed', [0, 4, 5])
def test_a_noisy_notch_keeps_its_edges_and_its_depth(seed):
    # notched_60 (1 mm deep over 8 mm): band medians put the stations next to the notch's
    # edges part way (1-3 stations off by 15-36 % in these draws), which made the notch stiffer
    # (mean -4.5 % of sag over 40 draws); each face's pieces and blurred steps place the edges
    mesh = make_notched_mesh(0.060, 0.015, 0.002, 0.030, 0.008, 0.001)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    _, clean = _sag(v, f, 'strip_60')
    _, geometry = _sag(*noisy(*dense(*outer_surface(v, f)), 0.0005, seed), 'strip_60')
    ratio = geometry.section.thicknesses / clean.section.thicknesses
    assert np.count_nonzero(clean.section.thicknesses < 0.0015) == 6
    assert np.all(np.abs(ratio - 1.0) < 0.10), ratio


@pytest.mark.parametrize('name, seed', [('strip_40', 0), ('strip_40', 1), ('strip_60', 31)])
def test_a_noisy_plain_strip_has_one_thickness_from_all_of_its_faces(name, seed):
    # strip_60 seed 31: with the BIC's 2 log n per piece its top face was cut by a 0.043 mm
    # step (sag -2.9 %); the modified BIC's 3 log n keeps it whole (geometry._step_pieces)
    _, clean = _sag(*_clean(name), name)
    _, geometry = _sag(*noisy(*dense(*outer_surface(*_clean(name))), 0.0005, seed), name)
    h = geometry.section.thicknesses
    assert np.ptp(h) == 0.0                      # one piece: no band's own noise
    assert h[0] == pytest.approx(clean.thickness, rel=0.02)


def test_a_vertex_counts_at_its_neighbours_mean_x():
    # geometry._ring_mean: the mean keeps a vertex's place on a clean uniform mesh and carries
    # sigma / sqrt(d + 1) of the noise (the value returned: its 90 % quantile over the mesh)
    import trimesh
    v, f = dense(*outer_surface(*_clean('strip_60')))
    mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    neighbours = trimesh.smoothing.laplacian_calculation(mesh).tocsr()
    sigma = 0.0005
    clean_mean, _ = _ring_mean(v[:, 0], neighbours, sigma)
    assert np.mean(np.abs(clean_mean - v[:, 0])) < 0.1 * sigma
    errors = []
    for seed in range(3):
        mean, spread = _ring_mean(noisy(v, f, sigma, seed)[0][:, 0], neighbours, sigma)
        errors.append(mean - clean_mean)
    sd = float(np.std(np.concatenate(errors)))
    degree = np.diff(neighbours.indptr)
    assert sd == pytest.approx(sigma * np.sqrt(np.mean(1.0 / (degree + 1.0))), rel=0.02)
    assert spread == pytest.approx(sd, rel=0.1) and spread < 0.4 * sigma


@pytest.mark.parametrize('seed', range(6))
def test_a_noisy_scan_is_as_long_as_its_end_faces(seed):
    # the ends from the end faces' own vertices: 0.04 mm sd in length over 20 draws of the
    # 40 mm strip; where the sliced area falls to half, the noise of every face near an end
    # counted (0.12 mm sd; 0.13 and 0.22 mm off in draws 1 and 4: 1.4 % of sag sd)
    scan = noisy(*dense(*outer_surface(*_clean('strip_40'))), 0.0005, seed)
    _, geometry = _sag(*scan, 'strip_40')
    assert geometry.length == pytest.approx(0.040, abs=0.00012)


STEPPED = ((0.0, 0.030, 0.0, 0.015, 0.0, 0.003), (0.030, 0.070, 0.0, 0.015, 0.0, 0.002))


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_a_noisy_step_keeps_both_thicknesses_in_a_level_frame(seed):
    # pegflex_lab's stepped_70: the principal axes of a part stepped on one face tilt (0.62 deg
    # here, a 0.77 mm ramp over its length, which the faces' pieces cut into steps: the thin
    # part 12.5 % thin in draw 0); the faces' normals and the slope they share level it
    mesh = _boxes(list(STEPPED))
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    reference, _ = _sag(v, f, 'strip_60')
    value, geometry = _sag(*noisy(*dense(*outer_surface(v, f)), 0.0005, seed), 'strip_60')
    h = geometry.section.thicknesses
    assert h.max() == pytest.approx(0.003, rel=0.015)
    assert h.min() == pytest.approx(0.002, rel=0.015)
    assert abs(float(geometry.rotation[0][2])) < np.sin(np.radians(0.2))   # along the faces
    # its noise from height differences along its faces' edges: the heights' spread over the
    # middle of the top face, across the step, read 0.62-0.70 mm
    assert geometry.quality.noise == pytest.approx(0.0005, rel=0.05)
    assert abs(value / reference - 1.0) < 0.05


@pytest.mark.parametrize('seed', [0, 1])
def test_a_noisy_taper_keeps_its_width_to_the_tip(seed):
    # each outer wall a line plus pieces: a staircase of pieces was 1-5 % off, the band medians
    # 4 % (the last bands, held inside the ends, gave the tip the width 1.5 mm further in).
    # A uniform 50k-face scan has ~900 vertices per outer wall: the width's error over 6 draws
    # had mean +0.006 mm and sd 0.035 mm (at most 0.09 mm, 0.9 % of the 10 mm tip)
    _, clean = _sag(*_clean('strip_80_tapered'), 'strip_80_tapered')
    scan = noisy(*dense(*outer_surface(*_clean('strip_80_tapered'))), 0.0005, seed)
    _, geometry = _sag(*scan, 'strip_80_tapered')
    assert np.allclose(geometry.section.widths, clean.section.widths, rtol=0, atol=0.00015)


@pytest.mark.parametrize('seed', [0, 1])
def test_a_noisy_strip_carries_one_solid_width_in_its_load_and_stiffness(seed):
    # a band's sliced area varies 4-5 % from station to station by noise alone; load and
    # stiffness took it station by station (2.4 % sd of sag on the 40 mm strip, 1.0 % now).
    # One solid width: constant, or a line where a wall's slope passes the BIC (about 1 % of
    # a straight strip's walls by chance: seed 1's); no station's own noise. Its level is the
    # sliced area's: where the noise exceeds the mesh's edge (0.5 mm against 0.3 mm at 50k
    # faces) the crumpled surface's enclosed volume varies ~1.3 % per draw
    scan = noisy(*dense(*outer_surface(*_clean('strip_40'))), 0.0005, seed)
    _, geometry = _sag(*scan, 'strip_40')
    section = geometry.section
    for q in (section.area, section.inertia):
        assert np.allclose(np.diff(q, 2), 0.0, rtol=0, atol=1e-9 * q.max())   # a line
        assert np.ptp(q) <= 0.02 * q.max()
    assert np.mean(section.area) == pytest.approx(0.015 * 0.002, rel=0.04)
    assert 12.0 * section.inertia[0] / section.area[0] == pytest.approx(
        section.thicknesses[0] ** 2, rel=0.01)


@pytest.mark.parametrize('seed', [0, 1])
def test_a_noisy_slot_keeps_its_solid_width_and_the_rest_is_one(seed):
    _, clean = _sag(*_clean('strip_80_holed'), 'strip_80_holed')
    scan = noisy(*dense(*outer_surface(*_clean('strip_80_holed'))), 0.0005, seed)
    _, geometry = _sag(*scan, 'strip_80_holed')
    ratio = geometry.section.area / clean.section.area
    slot = clean.section.area < 0.8 * clean.section.area.max()
    edge = np.convolve(slot, [1, 1, 1], mode='same') % 3 != 0   # next to a slot's end
    assert np.count_nonzero(slot) >= 8
    assert np.all(np.abs(ratio[slot & ~edge] - 1.0) < 0.05), ratio
    assert np.all(np.abs(ratio[~slot & ~edge] - 1.0) < 0.02), ratio


def test_levels_the_data_cannot_tell_apart_are_pooled():
    # a notch's two sides at one height share their vertices; a real step stays
    level, n = _pooled_levels(np.array([1.0, 0.0, 1.001]), np.array([1000.0, 500.0, 800.0]),
                              0.5, 8.0)
    assert level[0] == level[2] == pytest.approx((1000.0 + 0.8 * 1000.0 * 1.001) / 1800.0)
    assert n[0] == n[2] == 1800.0 and level[1] == 0.0 and n[1] == 500.0
    level, _ = _pooled_levels(np.array([1.0, 0.9]), np.array([1000.0, 1000.0]), 0.5, 8.0)
    assert level[0] == 1.0 and level[1] == 0.9          # 0.1 / (0.5 sqrt(2 / 1000)) = 4.5


@pytest.mark.parametrize('name', ['strip_40', 'strip_60', 'strip_80', 'strip_80_notched',
                                  'strip_80_holed', 'strip_80_tapered'])
def test_a_scan_from_above_without_its_underside_sags_within_10_percent(name):
    reference, clean = _sag(*_clean(name), name)
    for v, f in (one_sided(*_clean(name)), one_sided(*dense(*_clean(name), 20000))):
        value, geometry = _sag(v, f, name)
        assert abs(value / reference - 1.0) < 0.10
        assert geometry.quality.method == 'slice_closed'
        assert not geometry.quality.watertight and geometry.quality.open_edges > 0
        assert np.allclose(geometry.section.area, clean.section.area, rtol=0.02)
        assert geometry.thickness == pytest.approx(clean.thickness, rel=0.02)


@pytest.mark.parametrize('seed', [0, 1, 3])
def test_a_noisy_scan_from_above_is_modelled_with_its_seen_side_up(seed):
    # a scanner's view from above: no underside, and noise. The principal axes' sign is
    # arbitrary, and the closed-chain centroid (mid-thickness) fell on the noise's side: these
    # draws were refused with "0 vertices on its top face" (8 of 10 draws of strip_60)
    reference, clean = _sag(*_clean('strip_60'), 'strip_60')
    v, f = noisy(*one_sided(*dense(*outer_surface(*_clean('strip_60')))), 0.0005, seed)
    value, geometry = _sag(v, f, 'strip_60')
    assert geometry.quality.method == 'robust' and not geometry.quality.watertight
    assert float(geometry.rotation[2] @ np.array([0.0, 0.0, 1.0])) > 0.99   # seen side up
    assert geometry.thickness == pytest.approx(clean.thickness, rel=0.05)
    # the bottom is the walls' rim alone: strip_60 sd 2.4 %, -6.6 .. +4.3 % over 40 draws
    # (docs/benchmarks/scans.md, above+noise); no goal is set for noise and one side
    assert abs(value / reference - 1.0) < 0.15


@pytest.mark.parametrize('name', ['strip_60', 'strip_80_notched'])
def test_a_noisy_scan_from_above_takes_its_bottom_from_the_support_it_lies_on(name):
    # the conveyor's plane, which the cell knows: the bottom is no longer the walls' rim of a
    # few hundred noisy vertices (sd 4.0 % on the notched mesh, docs/benchmarks/scans.md) but
    # the plane, where the rim agrees with it; a plane the rim does not meet is not used
    reference, clean = _sag(*_clean(name), name)
    v, f = noisy(*one_sided(*dense(*outer_surface(*_clean(name)))), 0.0005, 0)
    floor = float(_clean(name)[0][:, 2].min())
    obj = CATALOGUE[name]

    def run(point, normal):
        support = None if point is None else (np.asarray(point), np.asarray(normal))
        return model_mesh(v, f, obj.material, obj.grasp_depth, support=support)
    on = run([0.01, -0.002, floor], [0.0, 0.0, 2.0])        # any point of it, any normal length
    quality = on.geometry.quality
    assert quality.on_support == 1.0 and quality.support_note == ''
    assert 'bottom on the support plane at 100 % of the stations' in quality.summary()
    assert abs(on.solution.tip_deflection / reference - 1.0) < 0.05
    assert np.allclose(on.geometry.section.thicknesses, np.interp(
        on.geometry.section.s, clean.section.s, clean.section.thicknesses), rtol=0.05)
    none = run(None, None)
    assert none.geometry.quality.on_support is None and 'support' not in \
        none.geometry.quality.summary()
    below = run([0.0, 0.0, floor - 0.001], [0.0, 0.0, 1.0])   # 1 mm off: not used, said so
    assert below.geometry.quality.on_support == 0.0
    assert "the scan's own bottom lies" in below.geometry.quality.support_note
    assert below.solution.tip_deflection == none.solution.tip_deflection
    edge = run([0.0, 0.0, floor], [0.0, 1.0, 0.0])           # on its side: not used, said so
    assert edge.geometry.quality.on_support == 0.0
    assert '90 deg from under the bottom face' in edge.geometry.quality.support_note
    clean_on = model_mesh(*_clean(name), obj.material, obj.grasp_depth,
                          support=(np.array([0.0, 0.0, floor]), np.array([0.0, 0.0, 1.0])))
    assert clean_on.geometry.quality.on_support == 0.0          # sliced as given: exact
    assert clean_on.solution.tip_deflection == reference
    with pytest.raises(ValueError, match='finite non-zero normal'):
        run([0.0, 0.0, floor], [0.0, 0.0, 0.0])


def test_small_holes_are_bridged_and_flagged():
    reference, clean = _sag(*_clean('strip_60'), 'strip_60')
    v, f = holed(*dense(*_clean('strip_60'), 30000), holes=6, radius=0.001, seed=4)
    value, geometry = _sag(v, f, 'strip_60')
    assert geometry.quality.method == 'slice_closed' and not geometry.quality.watertight
    assert abs(value / reference - 1.0) < 0.02
    # a slice through a hole is closed by a chord: at a corner it cuts off at most 2 r^2
    # (6.7 % of the 30 mm^2 section for r = 1 mm; seed 4 cuts one station by 6.1 %)
    error = geometry.section.area / clean.section.area - 1.0
    assert np.all(np.abs(error) <= 2.0 * 0.001 ** 2 / clean.section.area)
    assert np.mean(np.abs(error) < 0.01) >= 0.9
    assert np.allclose(geometry.section.inertia, clean.section.inertia, rtol=0.08)


def test_clean_meshes_keep_the_exact_slices_and_say_so():
    for name in ('strip_80', 'strip_80_notched', 'strip_80_holed'):
        geometry = analyse_mesh(*_clean(name), 0.0068, bounds=SizeBounds())
        quality = geometry.quality
        assert quality.method == 'slice' and quality.watertight and quality.open_edges == 0
        assert quality.noise == 0.0 and 0.8 < quality.fill <= 1.0
        assert 'watertight' in quality.summary() and 'exact slices' in quality.summary()
    box = analyse_mesh(*_clean('strip_80'), 0.0068).quality
    assert box.fill == pytest.approx(1.0) and box.section_variation < 1e-9


@pytest.mark.parametrize('name, text', [
    ('L thin', 'fills 16 % of its bounding box'),
    ('L thick', 'the centreline is not straight'),
    ('T branch', 'the centreline is not straight'),
    ('fork', 'the part branches'),
    ('bent', 'the centreline is not straight'),
])
def test_parts_that_are_no_strips_are_refused_with_what_was_found(name, text):
    v, f = non_strips()[name]
    with pytest.raises(NotAStrip, match=text):
        analyse_mesh(v, f, 0.0068, bounds=SizeBounds())
    analyse_mesh(v, f, 0.0068)  # without bounds (a study's own use) it is modelled


def test_the_non_strip_thresholds_are_bounds():
    v, f = non_strips()['bent']
    analyse_mesh(v, f, 0.0068, bounds=SizeBounds(max_offset_width=0.5))
    with pytest.raises(NotAStrip, match=r'across .* expected a straight strip \(at most 10 %'):
        analyse_mesh(v, f, 0.0068, bounds=SizeBounds(max_offset_width=0.1))


def test_a_noisy_l_part_is_refused_too():
    v, f = noisy(*dense(*non_strips()['L thick'], 40000), 0.0003, 0)
    with pytest.raises(NotAStrip, match='centreline is not straight'):
        analyse_mesh(v, f, 0.0068, bounds=SizeBounds())


def test_a_bare_surface_is_refused_with_what_was_expected():
    import trimesh
    box = trimesh.Trimesh(*dense(*_clean('strip_60'), 5000))
    box.update_faces(box.face_normals[:, 2] > 0.5)  # the top face alone: no walls, no support
    box.remove_unreferenced_vertices()
    from pegflex_model.geometry import MeshError
    with pytest.raises(MeshError, match='zero thickness.*expected a closed solid'):
        analyse_mesh(box.vertices, box.faces, 0.0068, bounds=SizeBounds())
