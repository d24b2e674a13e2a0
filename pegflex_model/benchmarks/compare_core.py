# SPDX-License-Identifier: Apache-2.0
"""
Issue #12 item 6: a faster core must model every scan as the old one did; this compares two.

Models a fixed set of meshes with the core first on PYTHONPATH and saves every result field
(geometry, section, beam solution, NURBS S_u / S_d, features, the verdict and its summary) or
the refusal (its type and message); with ``--against`` an earlier save, it prints how many
fields are bit-identical, the largest relative difference of the rest (max |a - b| / max |a|
per array) and every mismatch of a string, an integer, a shape or a refusal.

The meshes: the paper's strips (40/60/80 mm) and the shipped meshes (pegflex_lab/data/meshes),
each clean, dense (scans.outer_surface, ~50k faces), one-sided (clean and dense), holed and
noisy (0.5 mm, seeds 0 and 1); the catalogue's meshes (and the dense scans of three of them);
three dense scans in a random rigid pose; the non-strips (clean, dense, noisy); four invalid
meshes (a NaN vertex, millimetres, flat, inverted winding). Each is modelled at the defaults,
and the paper strips and shipped meshes also with ``grasp_end='max_x'`` and with pitch 0.3 rad
under the elastica. Run from the workspace (ROS-free)::

    PYTHONPATH=OLD/pegflex_model:pegflex_common python pegflex_model/benchmarks/compare_core.py \
        --save /tmp/old.pkl
    PYTHONPATH=pegflex_model:pegflex_common python pegflex_model/benchmarks/compare_core.py \
        --against /tmp/old.pkl
"""

import argparse
import dataclasses
import glob
import os
import pickle

import numpy as np
from pegflex_model import geometry
from pegflex_model.catalogue import CATALOGUE, make_strip_mesh
from pegflex_model.constants import DEFAULT_GRASP_DEPTH
from pegflex_model.features import feature_vector
from pegflex_model.pipeline import model_mesh
from pegflex_model.scans import dense, holed, noisy, non_strips, one_sided, outer_surface
from pegflex_model.validate import THICKNESS, WIDTH

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED = os.path.join(HERE, '..', '..', 'pegflex_lab', 'data', 'meshes')
#: The keyword arguments each mesh is modelled with (the catalogue's and the invalid: the first).
VARIANTS = ({}, {'grasp_end': 'max_x'}, {'pitch': 0.3, 'model': 'elastica'})


def cases() -> dict:
    """Return {(name, condition): (vertices, faces)} of every mesh compared."""
    import trimesh
    objects = {}
    for length in (40, 60, 80):
        mesh = make_strip_mesh(length * 1e-3, WIDTH, THICKNESS)
        objects[f'paper_{length}'] = (np.asarray(mesh.vertices), np.asarray(mesh.faces))
    for path in sorted(glob.glob(os.path.join(SHIPPED, '*.stl'))):
        mesh = trimesh.load(path)
        objects[os.path.basename(path)[:-4]] = (np.asarray(mesh.vertices),
                                                np.asarray(mesh.faces))
    for name, obj in CATALOGUE.items():
        objects['cat_' + name] = (np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.faces))
    out = {}
    for name, clean in objects.items():
        out[(name, 'clean')] = clean
        if name.startswith('cat_') and name not in ('cat_strip_60', 'cat_strip_80_holed',
                                                    'cat_strip_80_tapered'):
            continue
        thick = dense(*outer_surface(*clean), target_faces=50000)
        out[(name, 'dense')] = thick
        out[(name, 'one-sided')] = one_sided(*clean)
        out[(name, 'one-sided-d')] = one_sided(*thick)
        out[(name, 'holes')] = holed(*thick, holes=5, radius=0.001, seed=1)
        for seed in range(2):
            out[(name, f'noise s{seed}')] = noisy(*thick, 0.0005, seed)
    rng = np.random.default_rng(7)
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    q[:, 0] *= np.sign(np.linalg.det(q))
    for key in (('paper_60', 'dense'), ('paper_60', 'noise s0'), ('notched_60', 'one-sided-d')):
        v, f = out[key]
        out[(key[0], key[1] + ' posed')] = (v @ q.T + np.array([0.1, -0.2, 0.3]), f)
    for name, mesh in non_strips().items():
        out[('nonstrip ' + name, 'clean')] = mesh
        out[('nonstrip ' + name, 'dense')] = dense(*mesh, target_faces=50000)
        out[('nonstrip ' + name, 'noisy')] = noisy(*out[('nonstrip ' + name, 'dense')], 0.0005,
                                                   0)
    v, f = out[('paper_60', 'dense')]
    out[('bad', 'nan')] = (np.where(np.arange(v.shape[0])[:, None] == 5, np.nan, v), f)
    out[('bad', 'mm')] = (v * 1000.0, f)
    out[('bad', 'flat')] = (v * np.array([1.0, 1.0, 0.0]), f)
    out[('bad', 'inverted')] = (v, f[:, ::-1])
    return out


def _flatten(value, prefix: str, out: dict) -> None:
    """Put every leaf field of nested dataclasses into ``out`` under a dotted name."""
    if dataclasses.is_dataclass(value):
        for field in dataclasses.fields(value):
            _flatten(getattr(value, field.name), f'{prefix}.{field.name}', out)
    else:
        out[prefix] = value


def results() -> dict:
    """Return {(name, condition, variant): {field: value}} or {'error': (type, message)}."""
    material = CATALOGUE['strip_60'].material
    out = {}
    for key, (v, f) in cases().items():
        for i, kwargs in enumerate(VARIANTS):
            if i and key[0].startswith(('cat_', 'bad')):
                continue
            try:
                deformation = model_mesh(v, f, material, DEFAULT_GRASP_DEPTH, **kwargs)
                fields = {}
                _flatten(deformation, 'deformation', fields)
                fields['features'] = feature_vector(deformation)
                fields['summary'] = deformation.geometry.quality.summary()
            except Exception as exc:  # a refusal is a result too
                fields = {'error': (type(exc).__name__, str(exc))}
            out[key + (i,)] = fields
    return out


def compare(old: dict, new: dict) -> int:
    """Print the comparison; return the number of mismatches."""
    bad = [('case', key) for key in sorted(set(old) ^ set(new), key=str)]
    fields = identical = 0
    worst, where = 0.0, None
    for key in sorted(set(old) & set(new), key=str):
        a, b = old[key], new[key]
        if a.keys() != b.keys():
            bad.append((key, a.get('error'), b.get('error')))
            continue
        for name in a:
            fields += 1
            x, y = a[name], b[name]
            if isinstance(x, (str, tuple, bool, int)) or x is None:
                if x == y:
                    identical += 1
                else:
                    bad.append((key, name, x, y))
                continue
            x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
            if x.shape != y.shape:
                bad.append((key, name, x.shape, y.shape))
            elif np.array_equal(x, y, equal_nan=True):
                identical += 1
            else:
                rel = float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(x))), 1e-300))
                if rel > worst:
                    worst, where = rel, (key, name)
    refused = sum('error' in r for r in new.values())
    print(f'{len(new)} results ({refused} refusals), {fields} fields: {identical} '
          f'bit-identical; largest relative difference {worst:.3g}'
          + (f' ({where[0]}, {where[1]})' if where else '') + f'; {len(bad)} mismatches')
    for item in bad:
        print('MISMATCH', item)
    return len(bad)


def main() -> int:
    """Save or compare; exit 1 on a mismatch."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--save', default='', help='pickle the results of this core here')
    parser.add_argument('--against', default='', help='compare with the results saved here')
    args = parser.parse_args()
    print(f'core: {geometry.__file__}')
    new = results()
    if args.save:
        with open(args.save, 'wb') as f:
            pickle.dump(new, f)
    if args.against:
        with open(args.against, 'rb') as f:
            return 1 if compare(pickle.load(f), new) else 0
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
