# SPDX-License-Identifier: Apache-2.0
"""
Synthetic sweeps shaped like the paper's Table 1 / Fig. 7, for tests, benchmarks and demos.

Each object has a feature vector; its successful control points fill a near-convex blob (an
ellipsoid) of the cp grid, with clearance falling from the blob's centre to its rim, as in
the simulated sweeps of paper section 4.1. Failures outside the blob carry clearance 0.
"""

import math
from typing import Optional

import numpy as np

from .store import ExperienceArrays


def sweep(objects: int = 3, per_object: int = 8000, dimension: int = 10,
          seed: int = 0, success_only: bool = False,
          lower: float = -0.5, upper: float = 1.5) -> ExperienceArrays:
    """
    Return a synthetic sweep: ``per_object`` cps per object on a jittered grid of the box.

    :param objects: number of objects (features spaced apart by about 0.1 per axis).
    :param per_object: control points tried per object.
    :param dimension: feature dimension d.
    :param seed: random seed (the result is deterministic for a seed).
    :param success_only: keep only the successful attempts.
    :param lower: lower bound of the cp box on every axis.
    :param upper: upper bound of the cp box on every axis.
    """
    rng = np.random.default_rng(seed)
    ids, feats, cps, succ, clear = [], [], [], [], []
    base = np.linspace(0.0, 1.0, dimension)
    for o in range(objects):
        f = (0.05 + 0.1 * o) * (base + 0.5) + rng.normal(0.0, 0.002, dimension)
        centre = np.array([0.5 + 0.15 * o, 0.6 - 0.1 * o, 0.55 + 0.05 * o])
        radii = np.array([0.35, 0.25, 0.3]) / (1.0 + 0.3 * o)
        cp = rng.uniform(lower, upper, (per_object, 3))
        r = np.sqrt((((cp - centre) / radii) ** 2).sum(1))
        ok = r < 1.0
        c = np.where(ok, 0.006 * (1.0 - r) + rng.uniform(0.0, 0.0005, per_object), 0.0)
        ids.append(np.full(per_object, f'strip-{o}'))
        feats.append(np.tile(f, (per_object, 1)))
        cps.append(cp)
        succ.append(ok)
        clear.append(c)
    arr = ExperienceArrays(np.concatenate(ids), np.vstack(feats), np.vstack(cps),
                           np.concatenate(succ), np.concatenate(clear),
                           np.full(objects * per_object, 'sim'),
                           np.zeros(objects * per_object))
    return select(arr, arr.success) if success_only else arr


def successes(n: int, objects: int = 3, dimension: int = 10, seed: int = 0,
              rng: Optional[np.random.Generator] = None) -> ExperienceArrays:
    """
    Return exactly ``n`` successful experiences, distributed as :func:`sweep`'s successes.

    Drawn directly (no rejected attempts, O(n) time and memory): objects in proportion to
    their blob volumes, cps uniform in each blob (an ellipsoid inside the box), clearance
    ``0.006 (1 - r) + U(0, 0.0005)`` at ellipsoid radius r, features as :func:`sweep`'s.
    """
    rng = rng or np.random.default_rng(seed)
    base = np.linspace(0.0, 1.0, dimension)
    frng = np.random.default_rng(seed)
    feats, centres, radii = [], [], []
    for o in range(objects):
        feats.append((0.05 + 0.1 * o) * (base + 0.5) + frng.normal(0.0, 0.002, dimension))
        centres.append([0.5 + 0.15 * o, 0.6 - 0.1 * o, 0.55 + 0.05 * o])
        radii.append(np.array([0.35, 0.25, 0.3]) / (1.0 + 0.3 * o))
    radii = np.array(radii)
    volume = radii.prod(1)
    obj = np.sort(rng.choice(objects, n, p=volume / volume.sum()))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    r = rng.uniform(0.0, 1.0, n) ** (1.0 / 3.0)
    cp = np.asarray(centres)[obj] + direction * r[:, None] * radii[obj]
    clear = 0.006 * (1.0 - r) + rng.uniform(0.0, 0.0005, n)
    names = np.array([f'strip-{o}' for o in range(objects)])
    return ExperienceArrays(names[obj], np.asarray(feats)[obj], cp, np.ones(n, dtype=bool),
                            clear, np.full(n, 'sim'), np.zeros(n))


def select(arr: ExperienceArrays, index: np.ndarray) -> ExperienceArrays:
    """Return the rows ``index`` (mask or integer array) of ``arr``."""
    return ExperienceArrays(*(getattr(arr, n)[index] for n in (
        'object_id', 'features', 'cp', 'success', 'min_clearance', 'source', 'created_at')))


def many_objects(n: int, objects: int, dimension: int = 3, spacing: float = 0.0,
                 seed: int = 0, jitter: float = 0.0) -> ExperienceArrays:
    """
    Return ``n`` successes of many objects with distinct features (production-scale stores).

    :param n: successful experiences in all (objects drawn uniformly, sorted by object).
    :param objects: number of objects; object o is ``obj-o``.
    :param dimension: feature dimension d.
    :param spacing: 0: features uniform in [0, 1]^d; > 0: on a cubic lattice of this spacing
        (the first ``objects`` lattice points, row-major over the first three axes, the other
        axes 0.5).
    :param seed: random seed (deterministic for a seed).
    :param jitter: per-particle feature noise N(0, jitter^2) per component (0: none), so that
        no two particles share features; clipped to >= 0 (features are norms).
    Each object's cps fill an ellipsoid (centre uniform in [0.1, 0.9]^3, radii in [0.1, 0.3],
    normalised cp units) with clearance ``0.006 (1 - r) + U(0, 0.0005)``, as :func:`successes`.
    """
    rng = np.random.default_rng(seed)
    if spacing > 0.0:
        side = int(math.ceil(objects ** (1.0 / 3.0)))
        lattice = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing='ij'),
                           axis=-1).reshape(-1, 3)[:objects] * spacing
        feats = np.full((objects, dimension), 0.5)
        feats[:, :min(3, dimension)] = lattice[:, :min(3, dimension)]
    else:
        feats = rng.uniform(0.0, 1.0, (objects, dimension))
    centres = rng.uniform(0.1, 0.9, (objects, 3))
    radii = rng.uniform(0.1, 0.3, (objects, 3))
    obj = np.sort(rng.integers(0, objects, n))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    r = rng.uniform(0.0, 1.0, n) ** (1.0 / 3.0)
    cp = centres[obj] + direction * r[:, None] * radii[obj]
    clear = 0.006 * (1.0 - r) + rng.uniform(0.0, 0.0005, n)
    f = feats[obj]
    if jitter > 0.0:
        f = np.maximum(f + rng.normal(0.0, jitter, f.shape), 0.0)
    names = np.array([f'obj-{o}' for o in range(objects)])
    return ExperienceArrays(names[obj], f, cp, np.ones(n, dtype=bool), clear,
                            np.full(n, 'sim'), np.zeros(n))
