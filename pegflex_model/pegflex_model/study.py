# SPDX-License-Identifier: Apache-2.0
"""
The learning study's objects: a dense training catalogue and a held-out set (ROS-free).

Both are drawn from the same ranges (silicone strips 40-80 mm long, 10-20 mm wide, 1.5-3 mm
thick, E 3.0-5.0 MPa, density 1150 kg/m^3), with a scrambled Sobol sequence of its own seed
each (scipy.stats.qmc), so the held-out objects lie inside the training range without being
any training object. Every fifth training object and every third held-out one has a varying
section (tapered, notched, holed, stepped in thickness, in turn), placed and sized by the same
draw. Names are ``train_NN_<shape>`` and
``held_NN_<shape>``; :func:`pegflex_sim.objects.resolve` knows them, and
:func:`write_meshes` writes them as STL files for anything that takes mesh files (the held-out
set's varying sections are evaluated from such files).

Nothing here is tuned: the sizes and ranges are chosen before any result is seen, and no
setting or bandwidth is chosen on the held-out set. A held-out draw judges once: the first
(seed 23, evaluated 2026-12-17) was seen when the ``two_step_supported`` condition was
chosen (pegflex_lab.evaluation), so it is retired and :data:`HELD_OUT_SEED` is a new draw.
"""

import os
from typing import Dict, List, Tuple

import numpy as np

#: (low, high) of each drawn quantity: length, width, thickness [m], E [Pa].
RANGES = {'length': (0.040, 0.080), 'width': (0.010, 0.020), 'thickness': (0.0015, 0.003),
          'youngs_modulus': (3.0e6, 5.0e6)}
DENSITY = 1150.0  # [kg/m^3] silicone
TRAINING_SIZE, HELD_OUT_SIZE = 48, 24
SHAPES = ('tapered', 'notched', 'holed', 'stepped')
#: The held-out set's Sobol seed (the study pages name it); 23 was the retired first draw.
HELD_OUT_SEED = 31
_SEEDS = {'train': 11, 'held': HELD_OUT_SEED}
_VARYING_EVERY = {'train': 5, 'held': 3}


def _draws(kind: str, n: int) -> np.ndarray:
    from scipy.stats import qmc
    return qmc.Sobol(d=6, scramble=True, seed=_SEEDS[kind]).random_base2(7)[:n]  # 128 >= n


def _mesh(shape: str, length: float, width: float, thickness: float, a: float, b: float):
    from pegflex_model.catalogue import (_boxes, make_holed_mesh, make_notched_mesh,
                                         make_strip_mesh, make_tapered_mesh)
    if shape == 'uniform':
        return make_strip_mesh(length, width, thickness)
    if shape == 'tapered':  # the tip 50-90 % of the root's width
        return make_tapered_mesh(length, width, width * (0.5 + 0.4 * a), thickness)
    start = length * (0.35 + 0.35 * a)   # along the length, from the grasped end
    span = length * (0.08 + 0.10 * b)
    if shape == 'notched':  # a third to a half of the thickness cut from the top
        return make_notched_mesh(length, width, thickness, start, span,
                                 thickness * (0.33 + 0.17 * b))
    if shape == 'holed':  # a through-hole 30-50 % of the width
        return make_holed_mesh(length, width, thickness, start, span, width * (0.3 + 0.2 * b))
    if shape == 'stepped':  # the outer part 60-80 % as thick, from `start` on
        thin = thickness * (0.6 + 0.2 * b)
        return _boxes([(0.0, start, 0.0, width, 0.0, thickness),
                       (start, length, 0.0, width, 0.0, thin)])
    raise ValueError(f'unknown shape {shape!r}')


def _objects(kind: str, n: int) -> Dict[str, Tuple[object, object, str]]:
    from pegflex_model.material import Material
    out = {}
    for i, u in enumerate(_draws(kind, n)):
        values = {k: lo + (hi - lo) * u[j] for j, (k, (lo, hi)) in enumerate(RANGES.items())}
        k = _VARYING_EVERY[kind]
        shape = SHAPES[(i // k) % len(SHAPES)] if i % k == k - 1 else 'uniform'
        mesh = _mesh(shape, values['length'], values['width'], values['thickness'], u[4], u[5])
        material = Material(density=DENSITY, youngs_modulus=float(values['youngs_modulus']))
        name = f'{kind}_{i:02d}_{shape}'
        text = (f'{1e3 * values["length"]:.1f} x {1e3 * values["width"]:.1f} x '
                f'{1e3 * values["thickness"]:.2f} mm, E {values["youngs_modulus"] / 1e6:.2f} '
                f'MPa, {shape}')
        out[name] = (mesh, material, text)
    return out


_CACHE: Dict[str, Dict[str, Tuple[object, object, str]]] = {}


def catalogue() -> Dict[str, Tuple[object, object, str]]:
    """Return every study object: name -> (trimesh mesh [m], Material, description)."""
    if not _CACHE:
        _CACHE['all'] = {**_objects('train', TRAINING_SIZE), **_objects('held', HELD_OUT_SIZE)}
    return _CACHE['all']


def training_names() -> List[str]:
    """Return the training objects' names (sorted)."""
    return sorted(n for n in catalogue() if n.startswith('train_'))


def held_out_names() -> List[str]:
    """Return the held-out objects' names (sorted)."""
    return sorted(n for n in catalogue() if n.startswith('held_'))


def write_meshes(folder: str, names: List[str]) -> List[str]:
    """
    Write study objects as STL files [m] into ``folder``; return the paths.

    Each file gets its sidecar (``<name>.yaml``: unit, Young's modulus, density; read by
    :func:`pegflex_sim.objects.resolve`), so the file is the same object as the name.
    """
    import yaml
    os.makedirs(folder, exist_ok=True)
    paths = []
    for name in names:
        mesh, material, _ = catalogue()[name]
        path = os.path.join(folder, f'{name}.stl')
        mesh.export(path)
        with open(os.path.join(folder, f'{name}.yaml'), 'w') as f:
            yaml.safe_dump({'unit': 'm', 'youngs_modulus': material.youngs_modulus,
                            'density': material.density,
                            'poisson_ratio': material.poisson_ratio}, f)
        paths.append(path)
    return paths
