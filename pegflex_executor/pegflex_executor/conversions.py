# SPDX-License-Identifier: Apache-2.0
"""
Message <-> core conversions of pegflex_executor (the one module that touches messages).

Poses: PlanarPose (x, z, pitch) in frame cell; the 3-D orientation of a pitch is the quaternion
(w, x, y, z) = (cos(pitch/2), 0, -sin(pitch/2), 0), a rotation about -y (PlanarPose.msg).
"""

import math
from typing import Sequence, Tuple

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
import numpy as np
from pegflex_common import cell_geometry
from pegflex_common.cell_geometry import CellGeometry
from pegflex_executor.trajectory import InvalidControlPoint, InvalidModel, Trajectory
from pegflex_msgs.msg import ControlPoint, DeformationModel, InsertionTrajectory, PlanarPose
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

#: Marker namespaces on /pegflex/markers.
MARKER_NAMESPACES = ('object', 'plate', 'curve', 'poses')


def pitch_quaternion(pitch: float) -> Quaternion:
    """Return the orientation of a planar pitch [rad] (rotation about -y of frame cell)."""
    x, y, z, w = cell_geometry.pitch_quaternion(pitch)
    return Quaternion(x=x, y=y, z=z, w=w)


def control_point_from_msg(msg: ControlPoint) -> np.ndarray:
    """
    Return the control point as a (3,) float array (x, z, pitch), normalised.

    :raises InvalidControlPoint: a component is NaN or infinite.
    """
    cp = np.array([msg.x, msg.z, msg.pitch], dtype=np.float64)
    if not np.all(np.isfinite(cp)):
        raise InvalidControlPoint(f'control point must be finite (x, z, pitch), got '
                                  f'{cp.tolist()}; (0.5, 0.5, 0.5) is the straight line')
    return cp


def model_from_msg(msg: DeformationModel) -> Tuple[object, object, str]:
    """
    Return (Section, Material, beam model name) of a DeformationModel.

    The beam model is ``msg.beam_model``, or 'auto' when it is empty.

    :raises InvalidModel: no centerline, non-finite values, or a section/material the model
        package rejects.
    """
    from pegflex_model.conversions import material_from_msg, section_from_model_msg
    cx = np.asarray(msg.centerline_x, dtype=np.float64)
    cz = np.asarray(msg.centerline_z, dtype=np.float64)
    if cx.size < 2 or cx.size != cz.size:
        raise InvalidModel(f'the deformation model has no centerline: centerline_x and '
                           f'centerline_z need >= 2 samples of equal length, got {cx.size} and '
                           f'{cz.size}')
    if not (np.all(np.isfinite(cx)) and np.all(np.isfinite(cz))):
        raise InvalidModel('the deformation model centerline has non-finite values')
    scalars = {'free_length': msg.free_length, 'length': msg.length,
               'thickness': msg.thickness, 'width': msg.width}
    for name, value in scalars.items():
        if not math.isfinite(value) or value <= 0.0:
            raise InvalidModel(f'the deformation model {name} must be a finite number > 0 m, '
                               f'got {value}')
    try:
        section = section_from_model_msg(msg)
        material = material_from_msg(msg.material)
    except ValueError as exc:
        raise InvalidModel(f'the deformation model cannot be used: {exc}')
    return section, material, (msg.beam_model or 'auto')


def planar_pose(pose: Sequence[float]) -> PlanarPose:
    """Return a PlanarPose of a (3,) pose (x [m], z [m], pitch [rad]), frame cell."""
    return PlanarPose(x=float(pose[0]), z=float(pose[1]), pitch=float(pose[2]))


def duration(seconds: float) -> Duration:
    """Return a builtin_interfaces Duration of ``seconds`` >= 0, rounded to the nanosecond."""
    total = int(round(seconds * 1e9))
    return Duration(sec=total // 1_000_000_000, nanosec=total % 1_000_000_000)


def duration_seconds(msg: Duration) -> float:
    """Return a Duration in seconds."""
    return msg.sec + msg.nanosec * 1e-9


def trajectory_to_msg(traj: Trajectory, object_id: str, stamp: Time,
                      frame_id: str = 'cell') -> InsertionTrajectory:
    """Return the InsertionTrajectory of a core Trajectory."""
    cp = traj.control_point
    return InsertionTrajectory(
        header=Header(stamp=stamp, frame_id=frame_id), object_id=object_id,
        start=planar_pose(traj.start), end=planar_pose(traj.end),
        control_point=ControlPoint(x=float(cp[0]), z=float(cp[1]), pitch=float(cp[2])),
        poses=[planar_pose(p) for p in traj.poses],
        time_from_start=[duration(t) for t in traj.times])


def trajectory_from_msg(msg: InsertionTrajectory) -> Tuple[np.ndarray, np.ndarray]:
    """Return (poses (n, 3), times (n,) [s]) of an InsertionTrajectory."""
    poses = np.array([[p.x, p.z, p.pitch] for p in msg.poses], dtype=np.float64).reshape(-1, 3)
    times = np.array([duration_seconds(d) for d in msg.time_from_start], dtype=np.float64)
    return poses, times


def path_msg(traj: Trajectory, stamp: Time, frame_id: str = 'cell',
             hole_y: float = 0.0) -> Path:
    """Return the gripper poses as a nav_msgs/Path in the insertion plane y = ``hole_y``."""
    header = Header(stamp=stamp, frame_id=frame_id)
    poses = [PoseStamped(header=header,
                         pose=Pose(position=Point(x=float(p[0]), y=hole_y, z=float(p[1])),
                                   orientation=pitch_quaternion(float(p[2]))))
             for p in traj.poses]
    return Path(header=header, poses=poses)


def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _cube(header: Header, ident: int, centre: Tuple[float, float, float],
          size: Tuple[float, float, float]) -> Marker:
    marker = Marker(header=header, ns='plate', id=ident, type=Marker.CUBE, action=Marker.ADD)
    marker.pose.position = Point(x=centre[0], y=centre[1], z=centre[2])
    marker.pose.orientation.w = 1.0
    marker.scale.x, marker.scale.y, marker.scale.z = size
    marker.color = _color(0.55, 0.55, 0.6, 0.8)
    return marker


def plate_markers(geometry: CellGeometry, header: Header) -> list:
    """Return four CUBE markers: the plate around its rectangular opening, frame cell."""
    g = geometry
    cx = g.hole_x + g.plate_thickness / 2.0
    band_z = (g.plate_height - g.hole_height) / 2.0
    band_y = (g.plate_width - g.hole_width) / 2.0
    z_off = (g.hole_height + band_z) / 2.0
    y_off = (g.hole_width + band_y) / 2.0
    slab_z = (g.plate_thickness, g.plate_width, band_z)
    slab_y = (g.plate_thickness, band_y, g.hole_height)
    return [
        _cube(header, 0, (cx, g.hole_y, g.hole_z + z_off), slab_z),
        _cube(header, 1, (cx, g.hole_y, g.hole_z - z_off), slab_z),
        _cube(header, 2, (cx, g.hole_y + y_off, g.hole_z), slab_y),
        _cube(header, 3, (cx, g.hole_y - y_off, g.hole_z), slab_y),
    ]


def _line(header: Header, ns: str, points: np.ndarray, y: float, width: float,
          color: ColorRGBA) -> Marker:
    marker = Marker(header=header, ns=ns, id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
    marker.pose.orientation.w = 1.0
    marker.scale.x = width
    marker.color = color
    marker.points = [Point(x=float(p[0]), y=y, z=float(p[1])) for p in points]
    return marker


def _arrow(header: Header, ident: int, pose: np.ndarray, y: float, length: float,
           color: ColorRGBA) -> Marker:
    marker = Marker(header=header, ns='poses', id=ident, type=Marker.ARROW, action=Marker.ADD)
    marker.pose.position = Point(x=float(pose[0]), y=y, z=float(pose[1]))
    marker.pose.orientation = pitch_quaternion(float(pose[2]))
    marker.scale.x, marker.scale.y, marker.scale.z = length, length / 8.0, length / 8.0
    marker.color = color
    return marker


def markers_msg(traj: Trajectory, geometry: CellGeometry, stamp: Time, thickness: float,
                frame_id: str = 'cell') -> MarkerArray:
    """
    Return the scene of a plan: the deformed object at P0, the plate, the curve, P0 and P1.

    :param thickness: [m] drawn width of the object's line strip.
    """
    header = Header(stamp=stamp, frame_id=frame_id)
    y = geometry.hole_y
    length = float(np.hypot(*np.ptp(traj.start_centerline, axis=0))) \
        if len(traj.start_centerline) else 0.02
    markers = [_line(header, 'object', traj.start_centerline, y, max(thickness, 1e-4),
                     _color(0.9, 0.45, 0.1))]
    markers += plate_markers(geometry, header)
    markers.append(_line(header, 'curve', traj.poses[:, :2], y, 0.001, _color(0.1, 0.6, 0.9)))
    markers.append(_arrow(header, 0, traj.start, y, max(length / 2.0, 0.01),
                          _color(0.1, 0.8, 0.2)))
    markers.append(_arrow(header, 1, traj.end, y, max(length / 2.0, 0.01),
                          _color(0.8, 0.1, 0.2)))
    return MarkerArray(markers=markers)
