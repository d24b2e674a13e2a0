# SPDX-License-Identifier: Apache-2.0
"""
Reproduce the paper's Table 2: maximum deflection of the 40/60/80 mm silicone strips.

Each strip is modelled from its mesh through :func:`pegflex_model.pipeline.model_mesh` with
every beam model and with the default (``auto``), at pitch 0; the maximum deflection is the
vertical drop of the tip in frame gripper. ``--json`` prints
``{"rows": [{"length_mm", "youngs_mpa", "measured_mm", "paper_mm", "default_mm",
"<model>_mm" for every model}, ...]}``; ``--calibrate`` also fits the grasp depth to the 80 mm
strip alone and prints the errors this leaves on the other two.
"""

import argparse
import json
import sys
from typing import List, Optional

from pegflex_model.catalogue import make_strip_mesh
from pegflex_model.constants import DEFAULT_GRASP_DEPTH, MODELS
from pegflex_model.material import Material
from pegflex_model.pipeline import model_mesh

#: (length [mm], E [MPa], measured mean [mm] or None, paper's own model [mm]).
TABLE_2 = ((40, 3.6, 2.25, 2.5), (60, 3.6, 10.25, 10.5), (80, 3.6, 29.25, 33.5),
           (80, 4.4, None, 28.3))
WIDTH, THICKNESS, DENSITY = 0.015, 0.002, 1150.0


def deflection_mm(length_mm: float, youngs_mpa: float, model: str,
                  grasp_depth: float = DEFAULT_GRASP_DEPTH) -> float:
    """Return the tip's vertical drop [mm] of a paper strip modelled from its mesh."""
    mesh = make_strip_mesh(length_mm * 1e-3, WIDTH, THICKNESS)
    material = Material(density=DENSITY, youngs_modulus=youngs_mpa * 1e6)
    result = model_mesh(mesh.vertices, mesh.faces, material, grasp_depth, 0.0, model)
    return result.solution.tip_deflection * 1e3


def rows(grasp_depth: float = DEFAULT_GRASP_DEPTH) -> List[dict]:
    """Return one dict per Table 2 case, with every model's deflection [mm]."""
    out = []
    for length_mm, youngs, measured, paper in TABLE_2:
        row = {'length_mm': length_mm, 'youngs_mpa': youngs, 'measured_mm': measured,
               'paper_mm': paper,
               'default_mm': round(deflection_mm(length_mm, youngs, 'auto', grasp_depth), 3)}
        for model in MODELS:
            row[model + '_mm'] = round(deflection_mm(length_mm, youngs, model, grasp_depth), 3)
        out.append(row)
    return out


def calibrate_grasp_depth(length_mm: float = 80, measured_mm: float = 29.25) -> float:
    """Return the grasp depth [m] at which the default model matches one strip."""
    from scipy.optimize import brentq
    return float(brentq(lambda gd: deflection_mm(length_mm, 3.6, 'auto', gd) - measured_mm,
                        0.0, 0.02, xtol=1e-7))


def leave_one_out(model: str = 'auto') -> List[dict]:
    """
    Calibrate the grasp depth on two measured strips, predict the third: one row per strip.

    The fit minimises the two strips' squared deflection errors (scipy's bounded scalar
    minimiser over 0..20 mm); ``error_mm`` is the held-out strip's prediction minus its measured
    mean, ``fit_error_mm`` the same for the one-strip calibration of the default model.
    """
    from scipy.optimize import minimize_scalar
    measured = [(length, youngs, mm) for length, youngs, mm, _ in TABLE_2 if mm is not None]
    out = []
    for k, (length, youngs, mm) in enumerate(measured):
        others = [m for i, m in enumerate(measured) if i != k]
        fit = minimize_scalar(lambda gd: sum((deflection_mm(ln, e, model, gd) - m) ** 2
                                             for ln, e, m in others),
                              bounds=(0.0, 0.02), method='bounded', options={'xatol': 1e-7})
        predicted = deflection_mm(length, youngs, model, float(fit.x))
        out.append({'length_mm': length, 'youngs_mpa': youngs, 'measured_mm': mm,
                    'grasp_depth_mm': round(float(fit.x) * 1e3, 3),
                    'predicted_mm': round(predicted, 3), 'error_mm': round(predicted - mm, 3)})
    return out


def worst_errors(table: List[dict]) -> dict:
    """Return each model's largest |deflection - measured| [mm] over the measured rows."""
    keys = ['paper', 'default'] + list(MODELS)
    return {k: round(max(abs(r[k + '_mm'] - r['measured_mm']) for r in table
                         if r['measured_mm'] is not None), 3) for k in keys}


def _table(table: List[dict], grasp_depth: float) -> str:
    head = (f'{"strip":>6} {"E MPa":>6} {"measured":>9} {"paper":>6} {"default":>8} ' +
            ' '.join(f'{m:>15}' for m in MODELS))
    lines = [f'Table 2 (maximum deflection [mm]), grasp depth {grasp_depth * 1e3:.2f} mm', head]
    for r in table:
        measured = '-' if r['measured_mm'] is None else f'{r["measured_mm"]:.2f}'
        lines.append(f'{r["length_mm"]:>4}mm {r["youngs_mpa"]:>6.1f} {measured:>9} '
                     f'{r["paper_mm"]:>6.2f} {r["default_mm"]:>8.2f} ' +
                     ' '.join(f'{r[m + "_mm"]:>15.2f}' for m in MODELS))
    errors = [abs(r['default_mm'] - r['measured_mm']) for r in table
              if r['measured_mm'] is not None]
    paper = [abs(r['paper_mm'] - r['measured_mm']) for r in table if r['measured_mm'] is not None]
    lines.append(f'largest error vs measured: default model {max(errors):.2f} mm, the '
                 f'paper model {max(paper):.2f} mm')
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    """Print the Table 2 reproduction (text, or JSON with --json)."""
    parser = argparse.ArgumentParser(prog='validate', description=__doc__.split('\n')[1])
    parser.add_argument('--json', action='store_true', help='print {"rows": [...]} as JSON')
    parser.add_argument('--grasp-depth', type=float, default=DEFAULT_GRASP_DEPTH,
                        help='jaw depth [m] (default %(default)s)')
    parser.add_argument('--calibrate', action='store_true',
                        help='fit the grasp depth on the 80 mm strip, report the other two')
    parser.add_argument('--leave-one-out', action='store_true',
                        help='also fit on two strips and predict the third, for each strip')
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    grasp_depth = args.grasp_depth
    if args.calibrate:
        grasp_depth = calibrate_grasp_depth()
    table = rows(grasp_depth)
    loo = leave_one_out() if args.leave_one_out else None
    if args.json:
        print(json.dumps({'rows': table, 'worst_error_mm': worst_errors(table),
                          **({'leave_one_out': loo} if loo is not None else {})}))
        return 0
    if args.calibrate:
        print(f'grasp depth calibrated on the 80 mm strip: {grasp_depth * 1e3:.3f} mm')
    print(_table(table, grasp_depth))
    for r in loo or []:
        print(f'leave {r["length_mm"]} mm out: grasp depth {r["grasp_depth_mm"]:.2f} mm fitted '
              f'on the other two, predicts {r["predicted_mm"]:.2f} mm (measured '
              f'{r["measured_mm"]:.2f}, error {r["error_mm"]:+.2f})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
