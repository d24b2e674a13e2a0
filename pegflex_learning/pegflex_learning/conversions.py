# SPDX-License-Identifier: Apache-2.0
"""The one module converting pegflex_msgs messages to core types and back."""

import math
from typing import Optional

import numpy as np
from pegflex_msgs.msg import ControlPoint
from pegflex_msgs.srv import AddExperience, GetControlPoint

from .density import QueryError, QueryResult
from .store import Experience, OutOfBounds

QUERY_ERROR_CODES = {
    'no_experiences': GetControlPoint.Response.NO_EXPERIENCES,
    'wrong_dimension': GetControlPoint.Response.WRONG_DIMENSION,
    'invalid_features': GetControlPoint.Response.INVALID_FEATURES,
    'no_support': GetControlPoint.Response.NO_SUPPORT,
}


def control_point_to_msg(cp: np.ndarray) -> ControlPoint:
    """Return a ControlPoint for cp (3,) (x, z, pitch), normalised."""
    return ControlPoint(x=float(cp[0]), z=float(cp[1]), pitch=float(cp[2]))


def control_point_from_msg(msg: ControlPoint) -> np.ndarray:
    """Return (3,) float (x, z, pitch) of a ControlPoint."""
    return np.array([msg.x, msg.z, msg.pitch], dtype=np.float64)


def fill_query_response(response: GetControlPoint.Response,
                        result: QueryResult) -> GetControlPoint.Response:
    """Fill a successful GetControlPoint response from a query result."""
    response.success = True
    response.error_code = GetControlPoint.Response.NONE
    response.control_point = control_point_to_msg(result.cp)
    response.density = float(result.density)
    response.expected_clearance = float(result.expected_clearance)
    response.particles = int(min(result.particles, 2 ** 32 - 1))
    response.message = (f'cp* from {result.particles} particles ({result.kernels} kernels, '
                        f'{result.iterations} iterations)')
    return response


def fill_query_error(response: GetControlPoint.Response,
                     error: QueryError) -> GetControlPoint.Response:
    """Fill a failed GetControlPoint response (success=false, code, message)."""
    response.success = False
    response.error_code = QUERY_ERROR_CODES[error.code]
    response.message = str(error)
    return response


def experience_from_request(request: AddExperience.Request) -> Experience:
    """Return the Experience of an AddExperience request (ValueError when invalid)."""
    clearance = float(request.min_clearance)
    if not request.success and (not math.isfinite(clearance) or clearance < 0.0):
        clearance = 0.0   # ignored on failure (AddExperience.srv)
    return Experience(object_id=request.object_id,
                      features=np.asarray(request.features, dtype=np.float64),
                      cp=control_point_from_msg(request.control_point),
                      success=bool(request.success), min_clearance=clearance,
                      source=request.source)


def fill_add_rejection(response: AddExperience.Response, error: ValueError, dimension: int,
                       store_dimension: Optional[int]) -> AddExperience.Response:
    """
    Fill a refused AddExperience response: OUT_OF_BOUNDS, WRONG_DIMENSION or INVALID_ARGUMENT.

    :param error: what validation raised (OutOfBounds for a value outside its bounds).
    :param dimension: the request's feature count.
    :param store_dimension: the store's feature dimension (None while it is empty).
    """
    if isinstance(error, OutOfBounds):
        response.error_code = AddExperience.Response.OUT_OF_BOUNDS
    elif store_dimension is not None and dimension != store_dimension:
        response.error_code = AddExperience.Response.WRONG_DIMENSION
    else:
        response.error_code = AddExperience.Response.INVALID_ARGUMENT
    response.accepted = False
    response.message = f'rejected: {error}'
    return response
