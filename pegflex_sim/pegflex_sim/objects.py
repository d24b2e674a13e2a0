# SPDX-License-Identifier: Apache-2.0
"""
Objects by name or mesh file, as the scanner and the sweep see them (ROS-free).

A name is looked up in ``pegflex_model.catalogue.CATALOGUE`` (the paper's strips ``strip_40``,
``strip_60``, ``strip_80`` and others), then in the learning study's generated objects
(``train_NN_*``, ``held_NN_*``, :mod:`pegflex_model.study`); anything else is read as a mesh
file (STL, OBJ, PLY) with trimesh, with the default material (silicone Shore A 60) and grasp
depth unless given.

A mesh file may carry a sidecar beside it with the same stem (``part.stl`` -> ``part.yaml``)
that says what the file cannot: ``unit`` (of the mesh's coordinates: m, mm or inch; default m),
``grasp_end`` (heavier, min_x or max_x: which end the jaws hold; default heavier),
``youngs_modulus`` [Pa], ``density`` [kg/m^3], ``poisson_ratio`` [-], ``grasp_depth`` [m] and
``support_point`` with ``support_normal`` (three numbers each, the point in the mesh's unit: the
plane the part lay on when it was scanned, its normal pointing into the part; the model takes a
noisy scan's bottom from it, pegflex_model.geometry.analyse_mesh's ``support``).
Every key is optional; an unknown key or a bad value is refused with the file and key named.
Arguments given to :func:`resolve` win over the sidecar, except ``unit``: a file's own sidecar
says more than a default for the whole queue (the scanner's ``mesh_unit``).
"""

from dataclasses import dataclass, replace
import math
import os
from typing import Any, Dict, Iterator, List, Optional, Tuple

import numpy as np
from pegflex_model.constants import MESH_UNITS
from pegflex_model.geometry import GRASP_ENDS

MESH_SUFFIXES = ('.stl', '.obj', '.ply')
#: A mesh unit's length in metres (pegflex_model's one definition).
UNITS = MESH_UNITS
#: The ends a sidecar's ``grasp_end`` may name (a point needs the scanner's message).
SIDECAR_GRASP_ENDS = tuple(end for end in GRASP_ENDS if end != 'point')
#: The keys a mesh's sidecar may hold (see the module docstring).
SIDECAR_KEYS = ('unit', 'grasp_end', 'youngs_modulus', 'density', 'poisson_ratio',
                'grasp_depth', 'support_point', 'support_normal')
#: The sidecar's positive numbers.
_POSITIVE_KEYS = ('youngs_modulus', 'density', 'poisson_ratio', 'grasp_depth')


class ObjectError(ValueError):
    """An object name or mesh file could not be resolved."""


@dataclass(frozen=True)
class SimObject:
    """
    One object to scan or sweep.

    vertices : (n, 3) float, [m], object frame; faces : (m, 3) int
    material : pegflex_model.material.Material; grasp_depth : [m]
    grasp_end : which end the jaws hold (pegflex_model.geometry.GRASP_ENDS but ``point``)
    support : (point (3,) [m], normal (3,)) of the plane the part lies on, object frame, or None
    """

    object_id: str
    vertices: np.ndarray
    faces: np.ndarray
    material: Any
    grasp_depth: float
    source: str = ''
    grasp_end: str = 'heavier'
    support: Optional[Tuple[np.ndarray, np.ndarray]] = None


def catalogue_names() -> List[str]:
    """Return the catalogue's object names, sorted."""
    from pegflex_model.catalogue import CATALOGUE
    return sorted(CATALOGUE)


def resolve(name_or_path: str, material: Any = None,
            grasp_depth: Optional[float] = None, unit: str = 'm') -> SimObject:
    """
    Return the object for a catalogue name or a mesh file path.

    :param unit: the unit of a mesh file whose sidecar gives none (m, mm, inch).

    :raises ObjectError: unknown name, unreadable or empty mesh file.
    """
    from pegflex_model.catalogue import CATALOGUE
    from pegflex_model.constants import DEFAULT_GRASP_DEPTH
    from pegflex_model.material import SILICONE_SHORE_A60
    if name_or_path in CATALOGUE:
        item = CATALOGUE[name_or_path]
        return SimObject(item.name, np.asarray(item.mesh.vertices, dtype=np.float64),
                         np.asarray(item.mesh.faces, dtype=np.int64),
                         material or item.material,
                         item.grasp_depth if grasp_depth is None else float(grasp_depth),
                         'catalogue')
    if name_or_path.startswith(('train_', 'held_')):
        from pegflex_model.study import catalogue
        study = catalogue()
        if name_or_path in study:
            mesh, mat, _ = study[name_or_path]
            return SimObject(name_or_path, np.asarray(mesh.vertices, dtype=np.float64),
                             np.asarray(mesh.faces, dtype=np.int64), material or mat,
                             DEFAULT_GRASP_DEPTH if grasp_depth is None else float(grasp_depth),
                             'study')
    if not name_or_path.lower().endswith(MESH_SUFFIXES):
        raise ObjectError(f'unknown object {name_or_path!r}: not a catalogue name '
                          f'({", ".join(sorted(CATALOGUE))}) and not a mesh file '
                          f'({"/".join(MESH_SUFFIXES)})')
    vertices, faces = read_mesh(name_or_path)
    side = read_sidecar(name_or_path)
    object_id = os.path.splitext(os.path.basename(name_or_path))[0]
    if material is None:
        known = {k: side[k] for k in ('youngs_modulus', 'density', 'poisson_ratio') if k in side}
        try:
            material = replace(SILICONE_SHORE_A60, **known)
        except ValueError as exc:
            raise ObjectError(f'{sidecar_path(name_or_path)}: {exc}')
    if grasp_depth is None:
        grasp_depth = side.get('grasp_depth', DEFAULT_GRASP_DEPTH)
    if unit not in UNITS:
        raise ObjectError(f'mesh unit must be one of {", ".join(UNITS)}, got {unit!r}')
    scale = UNITS[side.get('unit', unit)]
    support = (side['support_point'] * scale, side['support_normal']) \
        if 'support_point' in side else None
    return SimObject(object_id, vertices * scale, faces, material,
                     float(grasp_depth), os.path.abspath(name_or_path),
                     side.get('grasp_end', 'heavier'), support)


def sidecar_path(mesh_path: str) -> str:
    """Return the sidecar file of a mesh file (same folder and stem, ``.yaml``)."""
    return os.path.splitext(mesh_path)[0] + '.yaml'


def read_sidecar(mesh_path: str) -> Dict[str, Any]:
    """
    Return a mesh file's sidecar as a dict ({} without one), checked key by key.

    :raises ObjectError: unreadable YAML, not a mapping, an unknown key or a bad value.
    """
    import yaml
    path = sidecar_path(mesh_path)
    if not os.path.isfile(path):
        return {}
    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ObjectError(f'sidecar {path!r} could not be read: {exc}')
    if not isinstance(data, dict):
        raise ObjectError(f'sidecar {path!r} must be a mapping of {", ".join(SIDECAR_KEYS)}')
    unknown = sorted(set(data) - set(SIDECAR_KEYS))
    if unknown:
        raise ObjectError(f'sidecar {path!r}: unknown key(s) {", ".join(map(str, unknown))}; '
                          f'expected {", ".join(SIDECAR_KEYS)}')
    if 'unit' in data and data['unit'] not in UNITS:
        raise ObjectError(f'sidecar {path!r}: unit must be one of {", ".join(UNITS)}, got '
                          f'{data["unit"]!r}')
    if data.get('grasp_end', 'heavier') not in SIDECAR_GRASP_ENDS:
        raise ObjectError(f'sidecar {path!r}: grasp_end must be one of '
                          f'{", ".join(SIDECAR_GRASP_ENDS)}, got {data["grasp_end"]!r}')
    for key in _POSITIVE_KEYS:
        if key in data:
            data[key] = _positive(path, key, data[key])
    if ('support_point' in data) != ('support_normal' in data):
        raise ObjectError(f'sidecar {path!r}: support_point and support_normal go together (the '
                          'plane the part lay on: a point of it and its normal)')
    for key in ('support_point', 'support_normal'):
        if key in data:
            data[key] = _vector(path, key, data[key])
    if 'support_normal' in data and not np.any(data['support_normal']):
        raise ObjectError(f'sidecar {path!r}: support_normal must not be zero (it points from '
                          'the plane into the part)')
    return data


def _vector(path: str, key: str, value: Any) -> np.ndarray:
    try:
        out = np.array([float(v) if not isinstance(v, bool) else math.nan for v in value])
    except (TypeError, ValueError):
        out = np.zeros(0)
    if out.shape != (3,) or not np.all(np.isfinite(out)):
        raise ObjectError(f'sidecar {path!r}: {key} must be three finite numbers (x, y, z), '
                          f'got {value!r}')
    return out


def _positive(path: str, key: str, value: Any) -> float:
    # YAML 1.1 reads 4.2e6 (no dot before the exponent's sign) as a string: take it too
    try:
        number = float(value) if not isinstance(value, bool) else math.nan
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number) or number <= 0:
        raise ObjectError(f'sidecar {path!r}: {key} must be a finite number > 0, got {value!r}')
    return number


def read_mesh(path: str) -> tuple:
    """Return (vertices (n, 3) float [m], faces (m, 3) int) of an STL/OBJ/PLY file."""
    import trimesh
    if not os.path.isfile(path):
        raise ObjectError(f'mesh file {path!r} does not exist')
    try:
        mesh = trimesh.load(path, force='mesh')
    except Exception as exc:  # trimesh raises many types on malformed files
        raise ObjectError(f'mesh file {path!r} could not be read: {exc}')
    vertices = np.asarray(getattr(mesh, 'vertices', np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, 'faces', np.zeros((0, 3))), dtype=np.int64)
    if len(vertices) < 4 or len(faces) < 4 or not np.all(np.isfinite(vertices)):
        raise ObjectError(f'mesh file {path!r} holds no usable closed triangle mesh '
                          f'({len(vertices)} vertices, {len(faces)} faces)')
    return vertices, faces


def folder_meshes(folder: str) -> List[str]:
    """Return the mesh files (STL, OBJ, PLY) of a folder, sorted by name."""
    if not os.path.isdir(folder):
        raise ObjectError(f'mesh folder {folder!r} does not exist')
    return sorted(os.path.join(folder, f) for f in os.listdir(folder)
                  if f.lower().endswith(MESH_SUFFIXES))


def model(obj: SimObject, pitch: float = 0.0, beam_model: str = 'auto') -> Any:
    """Return the pegflex_model Deformation of an object (raises the model's ValueErrors)."""
    from pegflex_model.pipeline import model_mesh
    return model_mesh(obj.vertices, obj.faces, obj.material, obj.grasp_depth, pitch,
                      beam_model, grasp_end=obj.grasp_end, support=obj.support)


def scan_noise(vertices: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Return vertices with isotropic Gaussian noise of ``sigma`` [m] (a scanner's error)."""
    if sigma < 0.0 or not np.isfinite(sigma):
        raise ValueError(f'scan noise must be a finite sigma >= 0 m, got {sigma}')
    if sigma == 0.0:
        return np.array(vertices, dtype=np.float64)
    return vertices + rng.normal(0.0, sigma, np.shape(vertices))


def iterate(names: List[str]) -> Iterator[SimObject]:
    """Yield resolved objects for names, mesh paths or folders (expanded to their meshes)."""
    for name in names:
        if os.path.isdir(name):
            for path in folder_meshes(name):
                yield resolve(path)
        else:
            yield resolve(name)
