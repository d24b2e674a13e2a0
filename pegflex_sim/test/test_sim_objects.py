# SPDX-License-Identifier: Apache-2.0
"""Objects from mesh files: the sidecar's unit and material, and its refusals."""

import numpy as np
from pegflex_model import study
from pegflex_model.catalogue import make_strip_mesh
from pegflex_model.material import SILICONE_SHORE_A60
from pegflex_sim.objects import ObjectError, resolve
import pytest


def _strip(path, scale=1.0):
    mesh = make_strip_mesh(0.06, 0.015, 0.002)
    mesh.apply_scale(scale)
    mesh.export(str(path))
    return path


def test_a_mesh_without_sidecar_is_metres_and_the_default_material(tmp_path):
    obj = resolve(str(_strip(tmp_path / 'plain.stl')))
    assert obj.object_id == 'plain' and obj.material == SILICONE_SHORE_A60
    assert np.ptp(obj.vertices[:, 0]) == pytest.approx(0.06)


def test_the_sidecar_gives_the_unit_and_the_material(tmp_path):
    path = _strip(tmp_path / 'cad.stl', scale=1e3)  # saved in millimetres, as CAD does
    (tmp_path / 'cad.yaml').write_text('unit: mm\nyoungs_modulus: 4.2e6\ndensity: 1200\n'
                                       'grasp_depth: 0.005\n')
    obj = resolve(str(path))
    assert np.ptp(obj.vertices[:, 0]) == pytest.approx(0.06)
    assert obj.material.youngs_modulus == 4.2e6 and obj.material.density == 1200.0
    assert obj.material.poisson_ratio == SILICONE_SHORE_A60.poisson_ratio
    assert obj.grasp_depth == 0.005
    assert resolve(str(path), grasp_depth=0.007).grasp_depth == 0.007  # arguments win


@pytest.mark.parametrize('text, match', [
    ('unit: cm\n', 'unit must be one of m, mm, inch'),
    ('colour: red\n', 'unknown key'),
    ('youngs_modulus: -3\n', 'youngs_modulus must be a finite number > 0'),
    ('poisson_ratio: 0.7\n', 'Poisson ratio must be in'),
    ('- 1\n- 2\n', 'must be a mapping'),
    ('unit: [\n', 'could not be read'),
    ('support_point: [0, 0, 0]\n', 'support_point and support_normal go together'),
    ('support_point: [0, 0]\nsupport_normal: [0, 0, 1]\n', 'support_point must be three'),
    ('support_point: [0, 0, 0]\nsupport_normal: [0, 0, 0]\n', 'support_normal must not be'),
    ('support_point: [0, 0, a]\nsupport_normal: [0, 0, 1]\n', 'support_point must be three'),
])
def test_a_bad_sidecar_is_refused_naming_the_file_and_the_key(tmp_path, text, match):
    path = _strip(tmp_path / 'part.stl')
    (tmp_path / 'part.yaml').write_text(text)
    with pytest.raises(ObjectError, match=match) as info:
        resolve(str(path))
    assert 'part.yaml' in str(info.value)


def test_the_sidecar_gives_the_plane_the_part_lay_on_in_its_unit(tmp_path):
    from pegflex_sim.objects import model
    path = _strip(tmp_path / 'cad.stl', scale=1e3)     # millimetres, 2 mm thick about z = 0
    (tmp_path / 'cad.yaml').write_text('unit: mm\nsupport_point: [0, 0, -1]\n'
                                       'support_normal: [0, 0, 1]\n')
    obj = resolve(str(path))
    point, normal = obj.support
    assert np.allclose(point, [0.0, 0.0, -0.001]) and np.allclose(normal, [0.0, 0.0, 1.0])
    assert resolve(str(_strip(tmp_path / 'plain.stl'))).support is None
    quality = model(obj).geometry.quality          # a clean mesh: sliced as given, plane unused
    assert quality.method == 'slice' and quality.on_support == 0.0


def test_a_written_study_mesh_is_the_same_object_as_its_name(tmp_path):
    name = study.held_out_names()[2]
    path, = study.write_meshes(str(tmp_path), [name])
    from_file, by_name = resolve(path), resolve(name)
    assert from_file.object_id == by_name.object_id
    assert from_file.material == by_name.material
    assert sorted(map(tuple, from_file.vertices.round(7))) == \
        sorted(map(tuple, by_name.vertices.round(7)))


def test_the_sidecar_says_which_end_is_held(tmp_path):
    from pegflex_model.catalogue import make_notched_mesh
    from pegflex_sim.objects import model
    make_notched_mesh(0.07, 0.015, 0.002, 0.008, 0.012, 0.001).export(str(tmp_path / 'n.stl'))
    plain = model(resolve(str(tmp_path / 'n.stl')))
    (tmp_path / 'n.yaml').write_text('grasp_end: min_x\n')
    held = resolve(str(tmp_path / 'n.stl'))
    assert held.grasp_end == 'min_x'
    assert model(held).solution.tip_deflection > 2.0 * plain.solution.tip_deflection
    (tmp_path / 'n.yaml').write_text('grasp_end: point\n')
    with pytest.raises(ObjectError, match='grasp_end must be one of heavier, min_x, max_x'):
        resolve(str(tmp_path / 'n.stl'))
