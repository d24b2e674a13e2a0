# SPDX-License-Identifier: Apache-2.0
"""
``plot_insertion``: the side-view picture of every insertion in a recorded bag.

``ros2run pegflex_sim plot_insertion BAG --out DIR [--object ID ...] [--geometry-file FILE]``
reads each object's /pegflex/deformation (the model), /pegflex/trajectory (the poses the arm
was sent) and /pegflex/outcome (the cell's verdict) from an MCAP bag the recorder wrote, and
writes ``DIR/<object_id>.png`` (:mod:`pegflex_sim.figure`). Exit 0, or 2 when the bag cannot
be read or holds no object with both a model and a trajectory.
"""

import argparse
import os
import sys
from typing import Any, Dict, List, Optional

import numpy as np

TOPICS = {'deformation': '/pegflex/deformation', 'trajectory': '/pegflex/trajectory',
          'outcome': '/pegflex/outcome'}


def insertions(bag_path: str) -> Dict[str, Dict[str, Any]]:
    """Return object_id -> {'deformation', 'trajectory', 'outcome'} messages (latest each)."""
    from rclpy.serialization import deserialize_message
    from pegflex_executor.bag import message_class, read_bag
    bag = read_bag(bag_path, TOPICS.values())
    by_topic = {v: k for k, v in TOPICS.items()}
    out: Dict[str, Dict[str, Any]] = {}
    for m in bag.messages:
        msg = deserialize_message(m.data, message_class(m.type_name))
        out.setdefault(msg.object_id, {})[by_topic[m.topic]] = msg
    return out


def picture(path: str, messages: Dict[str, Any], geometry: Any) -> Any:
    """Write one object's picture from its messages; return its numbers."""
    from pegflex_executor.conversions import model_from_msg, trajectory_from_msg
    from pegflex_sim.evaluate import prepare, SweepSettings
    from pegflex_sim.figure import draw
    section, material, beam_model = model_from_msg(messages['deformation'])
    poses, _ = trajectory_from_msg(messages['trajectory'])
    poses = np.asarray(poses, dtype=np.float64)
    settings = SweepSettings(model=beam_model)
    obj = prepare(messages['deformation'].object_id, section, material, geometry, settings,
                  start=poses[0])
    outcome = messages.get('outcome')
    return draw(path, obj.chain, poses, obj.angles_at(poses[:, 2]), geometry, obj.target_x,
                title=messages['deformation'].object_id,
                success=None if outcome is None else bool(outcome.success),
                reported_clearance=None if outcome is None else float(outcome.min_clearance))


def main(argv: Optional[List[str]] = None) -> int:
    parser = argparse.ArgumentParser(prog='plot_insertion', description='Side-view pictures '
                                     'of the insertions recorded in a bag (one PNG each).')
    parser.add_argument('bag', help='an MCAP bag written by the recorder')
    parser.add_argument('--out', required=True, help='folder for <object_id>.png')
    parser.add_argument('--object', nargs='*', default=None,
                        help='object ids to draw (default: every one in the bag)')
    parser.add_argument('--geometry-file', default='',
                        help="the cell geometry YAML (default: pegflex_common's)")
    args = parser.parse_args(argv)
    from pegflex_common.cell_geometry import load
    try:
        found = insertions(args.bag)
    except (OSError, ValueError) as exc:
        print(f'plot_insertion: cannot read {args.bag!r}: {exc}', file=sys.stderr)
        return 2
    ready = {k: v for k, v in found.items() if 'deformation' in v and 'trajectory' in v
             and (args.object is None or k in args.object)}
    if not ready:
        print(f'plot_insertion: {args.bag!r} holds no object with both a '
              f'{TOPICS["deformation"]} and a {TOPICS["trajectory"]} message'
              + (f' among {", ".join(args.object)}' if args.object else ''), file=sys.stderr)
        return 2
    geometry = load(args.geometry_file or None)
    os.makedirs(args.out, exist_ok=True)
    for object_id, messages in ready.items():
        path = os.path.join(args.out, f'{object_id}.png')
        pic = picture(path, messages, geometry)
        print(f'{path}: minimal clearance {pic.min_clearance * 1e3:.2f} mm at pose '
              f'{pic.closest_pose + 1}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
