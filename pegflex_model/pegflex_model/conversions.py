# SPDX-License-Identifier: Apache-2.0
"""The one module that converts pegflex_msgs messages to core types and back."""

from array import array
from typing import Optional, Tuple

from geometry_msgs.msg import Point, Pose, Quaternion
import numpy as np
from pegflex_model.constants import DEFAULT_POISSON_RATIO
from pegflex_model.material import Material
from pegflex_model.nurbs import NurbsSurface
from pegflex_model.section import Section
from pegflex_msgs.msg import (DeformationModel, Material as MaterialMsg,
                              NurbsSurface as NurbsSurfaceMsg, ObjectFeatures)


def material_from_msg(msg: MaterialMsg) -> Material:
    """Return the core Material; poisson_ratio 0 means 'not given' (0.49 assumed)."""
    nu = float(msg.poisson_ratio)
    return Material(density=float(msg.density), youngs_modulus=float(msg.youngs_modulus),
                    poisson_ratio=nu if nu != 0.0 else DEFAULT_POISSON_RATIO)


def material_to_msg(material: Material) -> MaterialMsg:
    """Return the Material message of a core Material."""
    return MaterialMsg(density=material.density, youngs_modulus=material.youngs_modulus,
                       poisson_ratio=material.poisson_ratio)


def section_from_model_msg(msg: DeformationModel) -> Section:
    """
    Return the Section carried by a DeformationModel (section_s/area/inertia, width, thickness).

    With the real extents section_width/section_thickness where it carries them.

    :raises ValueError: when the arrays are missing, of different lengths or invalid.
    """
    if len(msg.section_s) < 2:
        raise ValueError('the deformation model carries no section (section_s has '
                         f'{len(msg.section_s)} samples, expected >= 2)')
    n = len(msg.section_s)
    extents = len(msg.section_width) == n and len(msg.section_thickness) == n
    if not extents and (len(msg.section_width) or len(msg.section_thickness)):
        raise ValueError(f'section_width and section_thickness must have one value per '
                         f'section_s ({n}) or be empty, got {len(msg.section_width)} and '
                         f'{len(msg.section_thickness)}')
    return Section(s=np.asarray(msg.section_s, dtype=np.float64),
                   area=np.asarray(msg.section_area, dtype=np.float64),
                   inertia=np.asarray(msg.section_inertia, dtype=np.float64),
                   width=float(msg.width), thickness=float(msg.thickness),
                   widths=np.asarray(msg.section_width, dtype=np.float64) if extents else None,
                   thicknesses=np.asarray(msg.section_thickness, dtype=np.float64)
                   if extents else None)


def mesh_from_msg(mesh) -> Tuple[np.ndarray, np.ndarray]:
    """Return (vertices (n, 3) float [m], faces (m, 3) int) of a shape_msgs/Mesh."""
    vertices = np.array([(p.x, p.y, p.z) for p in mesh.vertices], dtype=np.float64)
    faces = np.array([t.vertex_indices for t in mesh.triangles], dtype=np.int64)
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def scan_mesh(scan) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return (vertices (n, 3) float [m], faces (m, 3) int) of a ScannedObject, packed or not.

    The packed fields (``mesh_vertices``, ``mesh_triangles``) are read without a copy per
    element; a scan with both encodings, or packed fields whose lengths are not whole
    vertices and triangles, is refused.

    :raises ValueError: with what was found and what is expected.
    """
    packed_v, packed_t = scan.mesh_vertices, scan.mesh_triangles
    if len(packed_v) == 0 and len(packed_t) == 0:
        return mesh_from_msg(scan.mesh)
    if len(scan.mesh.vertices) or len(scan.mesh.triangles):
        raise ValueError(f'the scan carries its mesh twice ({len(scan.mesh.vertices)} vertices '
                         f'in mesh and {len(packed_v) // 3} in mesh_vertices): expected either '
                         'shape_msgs/Mesh mesh or the packed mesh_vertices / mesh_triangles')
    if len(packed_v) % 3 or len(packed_t) % 3:
        raise ValueError(f'packed mesh of {len(packed_v)} vertex coordinates and '
                         f'{len(packed_t)} triangle indices: expected multiples of 3 (x, y, z '
                         'per vertex; three indices per triangle)')
    vertices = np.frombuffer(packed_v, dtype=np.float64) if isinstance(packed_v, array) \
        else np.asarray(packed_v, dtype=np.float64)
    faces = np.frombuffer(packed_t, dtype=np.uint32) if isinstance(packed_t, array) \
        else np.asarray(packed_t, dtype=np.uint32)
    return vertices.reshape(-1, 3), faces.astype(np.int64).reshape(-1, 3)


def support_from_msg(scan) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """Return a ScannedObject's support plane (point, normal), or None (a zero normal)."""
    n = scan.support_normal
    if n.x == 0.0 and n.y == 0.0 and n.z == 0.0:
        return None
    p = scan.support_point
    return np.array([p.x, p.y, p.z]), np.array([n.x, n.y, n.z])


def pack_mesh(vertices: np.ndarray, faces: np.ndarray) -> Tuple[array, array]:
    """Return (mesh_vertices, mesh_triangles) of a ScannedObject's packed mesh."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1)
    f = np.asarray(faces)
    if f.size and (f.min() < 0 or f.max() > np.iinfo(np.uint32).max):
        raise ValueError('face indices must lie in [0, 2^32)')
    packed_v, packed_t = array('d'), array('I')
    packed_v.frombytes(v.tobytes())
    packed_t.frombytes(np.ascontiguousarray(f, dtype=np.uint32).reshape(-1).tobytes())
    return packed_v, packed_t


def mesh_to_msg(vertices: np.ndarray, faces: np.ndarray):
    """Return a shape_msgs/Mesh of vertices (n, 3) [m] and faces (m, 3)."""
    from shape_msgs.msg import Mesh, MeshTriangle
    msg = Mesh()
    msg.vertices = [Point(x=float(x), y=float(y), z=float(z))
                    for x, y, z in np.asarray(vertices, dtype=np.float64)]
    msg.triangles = [MeshTriangle(vertex_indices=np.asarray(f, dtype=np.uint32))
                     for f in np.asarray(faces)]
    return msg


def surface_to_msg(surface: NurbsSurface) -> NurbsSurfaceMsg:
    """Return the NurbsSurface message (control points row-major, index i * count_v + j)."""
    points = surface.control_points.reshape(-1, 3)
    return NurbsSurfaceMsg(
        degree_u=surface.degree_u, degree_v=surface.degree_v,
        knots_u=surface.knots_u.tolist(), knots_v=surface.knots_v.tolist(),
        count_u=surface.count_u, count_v=surface.count_v,
        control_points=[Point(x=float(x), y=float(y), z=float(z)) for x, y, z in points],
        weights=surface.weights.reshape(-1).tolist())


def surface_from_msg(msg: NurbsSurfaceMsg) -> NurbsSurface:
    """
    Return the core NurbsSurface of a message.

    :raises ValueError: when counts, knots, points or weights are inconsistent or non-finite.
    """
    cu, cv = int(msg.count_u), int(msg.count_v)
    if cu * cv == 0 or len(msg.control_points) != cu * cv:
        raise ValueError(f'surface has {len(msg.control_points)} control points, expected '
                         f'count_u * count_v = {cu} * {cv} > 0')
    points = np.array([(p.x, p.y, p.z) for p in msg.control_points], dtype=np.float64)
    return NurbsSurface(degree_u=int(msg.degree_u), degree_v=int(msg.degree_v),
                        knots_u=np.asarray(msg.knots_u, dtype=np.float64),
                        knots_v=np.asarray(msg.knots_v, dtype=np.float64),
                        control_points=points.reshape(cu, cv, 3),
                        weights=np.asarray(msg.weights, dtype=np.float64).reshape(-1))


def deformation_to_msg(deformation, object_id: str = '', stamp=None) -> DeformationModel:
    """Return the DeformationModel message of a pipeline Deformation (every field filled)."""
    msg = DeformationModel()
    msg.header.frame_id = 'gripper'
    if stamp is not None:
        msg.header.stamp = stamp
    msg.object_id = object_id
    geometry, section, solution = deformation.geometry, deformation.section, deformation.solution
    msg.beam_model = solution.model
    msg.length = geometry.length
    msg.free_length = geometry.free_length
    msg.grasp_depth = geometry.grasp_depth
    msg.grasp_end = geometry.grasp_end
    msg.scan_pose = pose_msg(geometry.origin, geometry.rotation)
    msg.thickness = geometry.thickness
    msg.width = geometry.width
    msg.slenderness = geometry.slenderness
    msg.pitch = deformation.pitch
    msg.tip_deflection = solution.tip_deflection
    msg.tip_angle = solution.tip_angle
    msg.centerline_x = deformation.centerline_x.tolist()
    msg.centerline_z = deformation.centerline_z.tolist()
    msg.section_s = section.s.tolist()
    msg.section_area = section.area.tolist()
    msg.section_inertia = section.inertia.tolist()
    if section.widths is not None and section.thicknesses is not None:
        msg.section_width = section.widths.tolist()
        msg.section_thickness = section.thicknesses.tolist()
    msg.undeformed = surface_to_msg(deformation.undeformed)
    msg.deformed = surface_to_msg(deformation.deformed)
    msg.material = material_to_msg(deformation.material)
    quality = geometry.quality
    if quality is not None:
        msg.section_method = quality.method
        msg.scan_watertight = bool(quality.watertight)
        msg.scan_open_edges = int(quality.open_edges)
        msg.scan_fill = float(quality.fill)
        msg.scan_section_variation = float(quality.section_variation)
        msg.scan_noise = float(quality.noise)
        msg.scan_on_support = -1.0 if quality.on_support is None else float(quality.on_support)
        msg.scan_verdict = quality.summary()
    return msg


def pose_msg(origin: np.ndarray, rotation: np.ndarray) -> Pose:
    """Return the Pose of frame gripper in the mesh frame (origin (3,), rows = gripper axes)."""
    from scipy.spatial.transform import Rotation
    x, y, z = (float(v) for v in origin)
    q = Rotation.from_matrix(np.asarray(rotation, dtype=np.float64).T).as_quat()
    return Pose(position=Point(x=x, y=y, z=z),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                       w=float(q[3])))


def pose_from_msg(pose: Pose) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """
    Return (origin (3,), rotation (3, 3), rows = gripper axes) of :func:`pose_msg`'s Pose.

    None for a Pose that is no rotation (a zero or non-finite quaternion).
    """
    from scipy.spatial.transform import Rotation
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z,
                  pose.orientation.w], dtype=np.float64)
    if not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        return None
    origin = np.array([pose.position.x, pose.position.y, pose.position.z], dtype=np.float64)
    return origin, Rotation.from_quat(q).as_matrix().T


def surfaces_from_model_msg(msg: DeformationModel) -> Tuple[NurbsSurface, NurbsSurface, float]:
    """
    Return (undeformed, deformed, free_length) of a DeformationModel message.

    :raises ValueError: surfaces missing, inconsistent (different knots, counts or weights) or
        non-finite, or free_length not > 0.
    """
    free_length = float(msg.free_length)
    if not np.isfinite(free_length) or free_length <= 0.0:
        raise ValueError(f'model free_length must be > 0 m, got {free_length}')
    undeformed = surface_from_msg(msg.undeformed)
    deformed = surface_from_msg(msg.deformed)
    undeformed.check_shares_basis(deformed)
    return undeformed, deformed, free_length


def features_to_msg(values: np.ndarray, grid_u: int, grid_v: int, free_length: float,
                    object_id: str = '', header: Optional[object] = None) -> ObjectFeatures:
    """Return the ObjectFeatures message (values row-major, u outer, v inner)."""
    msg = ObjectFeatures(object_id=object_id, values=np.asarray(values, float).tolist(),
                         grid_u=int(grid_u), grid_v=int(grid_v), length=float(free_length))
    if header is not None:
        msg.header = header
    return msg


#: the catalogue object the model nodes model once at start-up (warm_up_scan)
WARM_UP_OBJECT = 'strip_40'


def warm_up_scan():
    """
    Return a ScannedObject of the catalogue's WARM_UP_OBJECT (packed mesh, no stamp).

    deformation_node and feature_node run it through their own path once before they
    subscribe: a process's first model pays for imports and first calls (1.4-1.6 s against
    53-61 ms for the next on a loaded 2-core machine, cold_start's logs), which would otherwise
    make the first object of a cold start miss the coordinator's topic_wait.
    """
    from pegflex_model.catalogue import CATALOGUE
    from pegflex_msgs.msg import ScannedObject
    item = CATALOGUE[WARM_UP_OBJECT]
    msg = ScannedObject(object_id=f'warm-up-{WARM_UP_OBJECT}',
                        material=material_to_msg(item.material),
                        grasp_depth=float(item.grasp_depth), grasp_end='heavier')
    msg.mesh_vertices, msg.mesh_triangles = pack_mesh(item.mesh.vertices, item.mesh.faces)
    return msg


def warm_up_model() -> DeformationModel:
    """Return the DeformationModel of warm_up_scan() (what feature_node warms up with)."""
    from pegflex_model.pipeline import model_mesh
    scan = warm_up_scan()
    vertices, faces = scan_mesh(scan)
    result = model_mesh(vertices, faces, material_from_msg(scan.material), scan.grasp_depth)
    return deformation_to_msg(result, scan.object_id)
