# SPDX-License-Identifier: Apache-2.0
"""
Task settings: how the cell presents an object to the hole (ROS-free, one definition).

A task setting fixes what the paper leaves to the cell: the hole's opening and how P0 is
chosen. ``tip-levelled`` is the planner's own P0 (:func:`pegflex_executor.trajectory.
plan_insertion`: the gripper pitched so that the modelled tip is level, ``standoff`` free
lengths in front of the hole), so P0 already encodes the model's sag. A ``fixed-p0-*`` setting
presents every object at one gripper pitch and height (a feeder's or fixture's pose, not
tip-levelled): the straight object's tip ``standoff`` free lengths in front of the hole, the
gripper ``start_dz`` above the hole centre, so the curve, not P0, has to bring the sagging tip
to the hole. P1 is the planner's in every setting.

The sweep, the stand-ins, ``evaluate``, ``two_step``, ``study`` and ``settings`` take a
setting by its key (``--task KEY``); a density swept in one setting is for that setting.
"""

from dataclasses import dataclass
from typing import Any, Dict, Optional

import numpy as np


@dataclass(frozen=True)
class TaskSetting:
    """
    One task setting (see the module docstring).

    key : str, what ``--task`` takes; name : str, the label of tables
    hole_height : [m] the plate's opening (None: the cell geometry's)
    start_pitch : [rad] the fixed P0's gripper pitch (None: the planner's tip-levelled P0)
    start_dz : [m] the fixed P0's gripper height above the hole centre
    """

    key: str
    name: str
    hole_height: Optional[float] = None
    start_pitch: Optional[float] = None
    start_dz: float = 0.0

    def geometry(self, base: Any) -> Any:
        """Return the cell geometry of this setting (``base`` with its hole, if it has one)."""
        if self.hole_height is None:
            return base
        return base.with_overrides({'hole_height': self.hole_height})

    def start(self, free_length: float, geometry: Any, limits: Any = None
              ) -> Optional[np.ndarray]:
        """
        Return this setting's P0 (x [m], z [m], pitch [rad], frame cell), None: the planner's.

        :param free_length: [m] the modelled object's free length.
        :param limits: pegflex_executor.trajectory.TrajectoryLimits (its ``standoff``).
        """
        if self.start_pitch is None:
            return None
        from pegflex_executor.trajectory import TrajectoryLimits
        limits = limits or TrajectoryLimits()
        pitch = float(self.start_pitch)
        x = geometry.hole_x - limits.standoff * free_length - free_length * np.cos(pitch)
        return np.array([x, geometry.hole_z + self.start_dz, pitch])


#: Every setting, by key, in the order of the tables.
TASKS: Dict[str, TaskSetting] = {t.key: t for t in (
    TaskSetting('tip-levelled', 'tip-levelled'),
    TaskSetting('hole-8mm', 'hole 8 mm', hole_height=0.008),
    TaskSetting('fixed-p0-0.3', 'fixed P0, pitch 0.3 rad', start_pitch=0.3),
    TaskSetting('fixed-p0-0.5-low', 'fixed P0, pitch 0.5 rad, 20 mm low', start_pitch=0.5,
                start_dz=-0.02),
)}
DEFAULT_TASK = 'tip-levelled'


def task(key: Optional[str]) -> TaskSetting:
    """Return the setting of a key (None: :data:`DEFAULT_TASK`); ValueError names the keys."""
    key = DEFAULT_TASK if key is None else key
    if key not in TASKS:
        raise ValueError(f'unknown task setting {key!r}; expected one of {", ".join(TASKS)}')
    return TASKS[key]
