# SPDX-License-Identifier: Apache-2.0
"""The one module of pegflex_sim that converts messages to core types and back."""

from typing import Any, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
import numpy as np
from pegflex_msgs.msg import ScannedObject
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray


def object_from_model(model: Any) -> Tuple[str, Any, Any]:
    """
    Return (object_id, Section, Material) of a DeformationModel message.

    :raises ValueError: no object_id, no section or no material (the message says which and
        where it comes from).
    """
    from pegflex_model.conversions import material_from_msg, section_from_model_msg
    if not model.object_id:
        raise ValueError('the deformation model has no object_id (expected a non-empty id)')
    if len(model.section_s) < 2:
        raise ValueError(f'the deformation model of {model.object_id!r} carries no section '
                         f'({len(model.section_s)} section_s samples, expected at least 2): '
                         'send the model /pegflex/compute_deformation returns')
    return model.object_id, section_from_model_msg(model), material_from_msg(model.material)


def extents_from_scan(scan: Any, model: Any, stations: int = 101
                      ) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """
    Return the real section extents of a scanned object along its free length, or None.

    The scan's mesh is placed as the model placed it (``model.scan_pose``: frame gripper in
    the mesh frame), then cut across at ``stations`` points from the clamp line to the tip
    (:func:`pegflex_sim.chain.section_extents`). None when the scan carries no mesh or the
    model no scan pose.

    :return: (s (k,) [m] from the clamp line, width (k,) [m], thickness (k,) [m]).
    """
    from pegflex_model.conversions import pose_from_msg, scan_mesh
    from pegflex_sim.chain import section_extents
    vertices, faces = scan_mesh(scan)
    pose = pose_from_msg(model.scan_pose)
    if len(vertices) < 4 or len(faces) < 4 or pose is None or \
            not float(model.free_length) > 0.0:
        return None  # no mesh, no usable pose or free length: the chain falls back to A and I
    origin, rotation = pose
    local = (vertices - origin) @ rotation.T
    free = float(model.free_length)
    s = np.linspace(0.0, free, int(stations))
    inset = 1e-6 * free  # a cut exactly on the clamp line or the tip face is ambiguous
    width, thickness = section_extents(local, faces, np.clip(s, inset, free - inset))
    return s, width, thickness


#: How a scan's mesh goes into ScannedObject: packed arrays, or a shape_msgs/Mesh.
MESH_ENCODINGS = ('packed', 'shape_msgs')


def scanned_object_msg(object_id: str, vertices: np.ndarray, faces: np.ndarray, material: Any,
                       grasp_depth: float, stamp: Time, frame_id: str,
                       grasp_end: str = 'heavier', encoding: str = 'packed',
                       support: Optional[Tuple[Sequence[float], Sequence[float]]] = None
                       ) -> ScannedObject:
    """
    Return the ScannedObject message of a scan (its mesh in ``encoding``).

    ``support``: (point, normal) [m] in the mesh frame, the plane the object lies on (None:
    not known; the message's zero normal).
    """
    from pegflex_model.conversions import material_to_msg, mesh_to_msg, pack_mesh
    msg = ScannedObject(header=Header(stamp=stamp, frame_id=frame_id), object_id=object_id,
                        material=material_to_msg(material), grasp_depth=float(grasp_depth),
                        grasp_end=grasp_end)
    if support is not None:
        (px, py, pz), (nx, ny, nz) = ((float(c) for c in v) for v in support)
        msg.support_point = Point(x=px, y=py, z=pz)
        msg.support_normal = Vector3(x=nx, y=ny, z=nz)
    if encoding == 'packed':
        msg.mesh_vertices, msg.mesh_triangles = pack_mesh(vertices, faces)
    elif encoding == 'shape_msgs':
        msg.mesh = mesh_to_msg(vertices, faces)
    else:
        raise ValueError(f'mesh encoding must be one of {", ".join(MESH_ENCODINGS)}, got '
                         f'{encoding!r}')
    return msg


def joint_state_msg(names: Sequence[str], positions: Sequence[float], stamp: Time
                    ) -> JointState:
    """Return a JointState of named positions [rad or m]."""
    return JointState(header=Header(stamp=stamp, frame_id=''), name=list(names),
                      position=[float(v) for v in positions])


def image_msg(rgb: np.ndarray, stamp: Time, frame_id: str) -> Image:
    """Return an rgb8 Image of an (h, w, 3) uint8 array."""
    h, w = rgb.shape[:2]
    return Image(header=Header(stamp=stamp, frame_id=frame_id), height=h, width=w,
                 encoding='rgb8', is_bigendian=0, step=3 * w, data=rgb.tobytes())


def _cube(header: Header, ns: str, ident: int, centre: Sequence[float],
          quat: Sequence[float], size: Sequence[float], color: Tuple[float, ...]) -> Marker:
    x, y, z, w = (float(v) for v in quat)
    return Marker(header=header, ns=ns, id=ident, type=Marker.CUBE, action=Marker.ADD,
                  pose=Pose(position=Point(x=float(centre[0]), y=float(centre[1]),
                                           z=float(centre[2])),
                            orientation=Quaternion(x=x, y=y, z=z, w=w)),
                  scale=Vector3(x=float(size[0]), y=float(size[1]), z=float(size[2])),
                  color=ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3]))


def markers_msg(geometry: Any, bodies: list, stamp: Time) -> MarkerArray:
    """
    Return the plate and the simulated object chain's bodies as markers in frame cell.

    The plate markers are the planner's own (one definition, namespace ``plate``); the chain
    is namespace ``sim_object`` so it never replaces the planner's ``object`` at P0.
    """
    from pegflex_executor.conversions import plate_markers
    header = Header(stamp=stamp, frame_id='cell')
    markers = plate_markers(geometry, header)
    for i, (centre, quat, size) in enumerate(bodies):
        markers.append(_cube(header, 'sim_object', i, centre, quat, size, (0.9, 0.3, 0.2, 1.0)))
    return MarkerArray(markers=markers)
