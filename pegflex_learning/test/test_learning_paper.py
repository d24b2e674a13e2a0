# SPDX-License-Identifier: Apache-2.0
"""The mode search on the shipped sweep of the paper's three strips (lattice plateau data)."""

from learning_oracle import brute_force_argmax
import numpy as np
from pegflex_learning.density import CompoundKDE, DensityConfig, TOL
from pegflex_learning.shipped import dataset_path
from pegflex_learning.store import read_arrays
import pytest

DATA = dataset_path()
PLATEAU = 1e-3          # stated density tolerance where the density is a broad plateau


@pytest.fixture(scope='module')
def paper():
    a = read_arrays(DATA)
    s = a.success
    kde = CompoundKDE.from_particles(a.object_id[s], a.features[s], a.cp[s],
                                     a.min_clearance[s], DensityConfig())
    feats = {o: a.features[a.object_id == o][0] for o in np.unique(a.object_id)}
    kde.successes = int(s.sum())
    return kde, feats


def test_the_sweep_is_the_lattice_plateau_this_search_is_for(paper):
    kde, feats = paper
    assert sorted(feats) == ['strip_40', 'strip_60', 'strip_80']
    assert kde.particles == kde.successes > 10000   # every success is a particle
    u = kde.kernels.u
    assert np.unique(np.round(u * 19, 6)).size == 20    # 20 lattice values per axis


@pytest.mark.parametrize('strip', ['strip_40', 'strip_60', 'strip_80'])
def test_paper_strip_argmax_agrees_with_brute_force(paper, strip):
    kde, feats = paper
    f0 = feats[strip]
    result = kde.query(f0)
    assert result.kernels > TOL.merge_above
    grid_cp, grid_density, step = brute_force_argmax(kde, f0, points=21)
    assert result.density >= grid_density * (1.0 - 1e-9)
    box = kde.config.box
    shift = np.abs(box.standardise(grid_cp) - result.u).max()
    if shift > step + 1e-9:
        # on the plateau: the grid points around cp* are within PLATEAU of the grid's best
        near = np.clip(np.round(result.u / step) * step + step * np.stack(np.meshgrid(
            *[[-1, 0, 1]] * 3, indexing='ij'), -1).reshape(-1, 3), 0.0, 1.0)
        assert kde.density(box.unstandardise(near), f0).max() >= (1 - PLATEAU) * grid_density
    assert result.density == pytest.approx(kde.density(result.cp[None], f0)[0], rel=1e-6)
    assert 0.0 < result.expected_clearance < 0.01
