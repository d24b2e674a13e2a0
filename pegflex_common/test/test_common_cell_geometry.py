# SPDX-License-Identifier: Apache-2.0
from pegflex_common import cell_geometry
import pytest


def test_yaml_and_code_defaults_agree():
    assert cell_geometry.load() == cell_geometry.CellGeometry()


def test_plate_back_face():
    geometry = cell_geometry.CellGeometry(hole_x=0.5, plate_thickness=0.01)
    assert geometry.plate_back_x == pytest.approx(0.51)


@pytest.mark.parametrize('bad', [{'hole_height': 0.0}, {'hole_width': -1.0},
                                 {'hole_x': float('nan')}, {'hole_height': 0.5}])
def test_rejects_bad_geometry(bad):
    with pytest.raises(ValueError):
        cell_geometry.CellGeometry().with_overrides(bad)


def test_rejects_unknown_field():
    with pytest.raises(ValueError, match='unknown cell geometry fields'):
        cell_geometry.CellGeometry().with_overrides({'hole_depth': 0.1})
