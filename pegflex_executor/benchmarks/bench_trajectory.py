# SPDX-License-Identifier: Apache-2.0
"""
Print how long planning takes: the levelling pitch (beam solves) and the sampled, timed curve.

Run: ``source install/setup.bash && python pegflex_executor/benchmarks/bench_trajectory.py``
"""

import math
import time

from pegflex_executor.trajectory import plan_insertion, time_parametrise
from pegflex_model import beam
from pegflex_model.material import Material
from pegflex_model.section import Section

REPEATS = 20


def _best(fn, repeats: int = REPEATS) -> float:
    best = float('inf')
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    """Print one line per object and one for the curve alone."""
    silicone = Material(density=1150.0, youngs_modulus=3.6e6)
    objects = [('strip40', Section.uniform(0.034, 0.015, 0.002), silicone),
               ('strip60', Section.uniform(0.054, 0.015, 0.002), silicone),
               ('strip80', Section.uniform(0.074, 0.015, 0.002), silicone),
               ('very_soft80', Section.uniform(0.074, 0.015, 0.002),
                Material(density=1150.0, youngs_modulus=2.0e6))]
    solve = beam.solve_beam
    calls = [0]

    def counted(*args, **kwargs):
        calls[0] += 1
        return solve(*args, **kwargs)

    plan_insertion(*objects[0][1:], (0.5, 0.5, 0.5))       # warm imports
    print(f'{"object":12s} {"model":10s} {"pitch[deg]":>10s} {"solves":>6s} {"poses":>6s} '
          f'{"T[s]":>6s} {"plan[ms]":>9s}')
    for name, section, material in objects:
        beam.solve_beam = counted
        calls[0] = 0
        traj = plan_insertion(section, material, (0.3, 1.2, 0.6))
        solves = calls[0]
        beam.solve_beam = solve
        seconds = _best(lambda: plan_insertion(section, material, (0.3, 1.2, 0.6)))
        print(f'{name:12s} {traj.beam_model:10s} {math.degrees(traj.start_pitch):10.3f} '
              f'{solves:6d} {len(traj.poses):6d} {traj.duration:6.2f} {seconds * 1e3:9.2f}')
    p0, p1 = (0.50, 0.32, 0.6), (0.57, 0.35, 0.0)
    for cp in ((0.5, 0.5, 0.5), (2.5, 0.5, -1.0)):
        traj = time_parametrise(p0, p1, cp)
        seconds = _best(lambda: time_parametrise(p0, p1, cp))
        print(f'curve only cp={cp}: {len(traj.poses)} poses, T={traj.duration:.2f} s, '
              f'{seconds * 1e3:.2f} ms')


if __name__ == '__main__':
    main()
