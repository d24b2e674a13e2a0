# SPDX-License-Identifier: Apache-2.0
"""
The conveyor's scanner queue (ROS-free): objects by catalogue name or mesh file, with noise.

Entries are catalogue names, mesh files (STL, OBJ, PLY) and the meshes of a folder, scanned in
order (and again from the start when ``loop``). Each scan gets a unique object id
``<name>-<n>``; optional Gaussian noise of ``noise`` [m] on every vertex models the scanner.
"""

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from pegflex_sim.objects import (folder_meshes, ObjectError, resolve, scan_noise, SimObject,
                                 UNITS)


@dataclass(frozen=True)
class Scan:
    """One scan: the object as seen, with its unique id."""

    object_id: str
    obj: SimObject
    vertices: np.ndarray


class ScanQueue:
    """
    The queue of objects arriving on the conveyor.

    :param names: catalogue names or mesh files.
    :param folder: a folder whose meshes are appended ('' for none).
    :param loop: start again when the queue is done.
    :param noise: [m] standard deviation of the vertex noise (0 = exact meshes).
    :param seed: of the noise generator.
    :param mesh_unit: the unit of mesh files without a sidecar ``unit`` (m, mm, inch).
    """

    def __init__(self, names: List[str], folder: str = '', loop: bool = False,
                 noise: float = 0.0, seed: int = 0, mesh_unit: str = 'm') -> None:
        if not np.isfinite(noise) or noise < 0.0:
            raise ValueError(f'noise must be a finite sigma >= 0 m, got {noise}')
        if mesh_unit not in UNITS:
            raise ValueError(f'mesh_unit must be one of {", ".join(UNITS)}, got {mesh_unit!r}')
        self.mesh_unit = mesh_unit
        self.entries = [n for n in names if n]
        self.problems: List[str] = []
        if folder:
            try:
                self.entries += folder_meshes(folder)
            except ObjectError as exc:
                self.problems.append(str(exc))
        self.loop, self.noise = loop, float(noise)
        self.rng = np.random.default_rng(seed)
        self.position, self.count = 0, 0

    def __len__(self) -> int:
        return len(self.entries)

    def pop(self) -> Optional[Scan]:
        """
        Return the next scan, or None when the queue is done.

        :raises ObjectError: the entry's name is unknown or its mesh unreadable (the queue
            moves on past it).
        """
        if self.position >= len(self.entries):
            if not self.loop or not self.entries:
                return None
            self.position = 0
        entry = self.entries[self.position]
        self.position += 1
        obj = resolve(entry, unit=self.mesh_unit)  # raises ObjectError, after advancing
        self.count += 1
        vertices = scan_noise(obj.vertices, self.noise, self.rng)
        return Scan(f'{obj.object_id}-{self.count:04d}', obj, vertices)
