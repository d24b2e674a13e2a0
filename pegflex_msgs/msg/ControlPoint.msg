# The learned middle control point of the rational Bezier insertion curve (paper eq. 9-11).
# Normalised per axis: 0 is the start pose P0, 1 the end pose P1; (0.5, 0.5, 0.5) is the
# straight line P0 -> P1. Values outside [0, 1] overshoot.

float64 x                         # [-] along x of frame cell
float64 z                         # [-] along z of frame cell
float64 pitch                     # [-] along the pitch angle
