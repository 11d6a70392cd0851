"""Bounds on what a ground station may command the SITL vehicle to fly: ArduCopter 4.6's checks, and the
harness's own reach limits.

ArduCopter (``GCS_Common.cpp`` ``location_from_command_t``, ``check_latlng``, ``Location::sanitize``,
``ArduCopter/GCS_Mavlink.cpp`` ``sane_vel_or_acc_vector``, ``AC_Fence::check_destination_within_fence``):

* a latitude beyond ±90° or a longitude beyond ±180° is refused; an altitude beyond ±:data:`LOCATION_ALT_MAX_M`
  (what ``Location``'s int32 centimetres hold) or NaN is refused;
* a velocity with a NaN component or one above 1000 m/s is not valid;
* with ``FENCE_ENABLE`` a destination above ``FENCE_ALT_MAX`` (``FENCE_TYPE`` bit 1), below ``FENCE_ALT_MIN``
  (bit 8) or farther than ``FENCE_RADIUS`` from home (bit 2) is refused.

The harness adds, fence or no fence (ArduCopter without a fence flies any target on Earth), a reach limit:
a destination farther than :data:`MAX_TARGET_DISTANCE_M` from home or higher than :data:`MAX_TARGET_ALT_M` above
it is refused as a fence breach would be. The defaults are the largest ``FENCE_RADIUS`` and ``FENCE_ALT_MAX`` that
ArduCopter accepts (``AC_Fence.cpp`` @Range); a run needing more sets ``max_target_distance_m`` /
``max_target_alt_m`` of the vehicle's endpoint.
"""

from __future__ import annotations

import math

LOCATION_ALT_MAX_M = 83_000.0  # AP_Common/Location.h LOCATION_ALT_MAX_M
MAX_SANE_VELOCITY = 1000.0  # m/s (or m/s²): sane_vel_or_acc_vector
MAX_TARGET_DISTANCE_M = 10_000.0  # harness: horizontal reach from home (FENCE_RADIUS's upper range)
MAX_TARGET_ALT_M = 1_000.0  # harness: ceiling above home (FENCE_ALT_MAX's upper range)
EARTH_RADIUS_M = 6_371_008.8
INT32_MIN = -(2**31)

# FENCE_TYPE bits (AC_Fence)
_ALT_MAX, _CIRCLE, _ALT_MIN = 1, 2, 8


def int32_of(x: float) -> int:
    """C's ``(int32_t)x`` as ArduPilot's x86 SITL computes it: truncation; NaN, ±inf and values out of range give
    INT32_MIN (the processor's "integer indefinite")."""
    if not math.isfinite(x) or not INT32_MIN <= x < 2**31:
        return INT32_MIN
    return int(x)


def valid_latlon(lat_deg: float, lon_deg: float) -> bool:
    """``check_latlng``: finite, |lat| ≤ 90°, |lon| ≤ 180°."""
    return math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90 and abs(lon_deg) <= 180


def valid_alt(alt_m: float) -> bool:
    """Whether an altitude fits ``Location`` (``location_from_command_t``): finite, |alt| ≤ 83 km."""
    return math.isfinite(alt_m) and abs(alt_m) <= LOCATION_ALT_MAX_M


def sane_vector(v) -> bool:
    """``sane_vel_or_acc_vector``: no NaN (nor inf), no component above 1000 (m/s or m/s²)."""
    return all(math.isfinite(x) and abs(x) <= MAX_SANE_VELOCITY for x in v)


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Great-circle distance between two points (m, spherical Earth): the antipode is 20,000 km away, not the
    12,742 km chord a local NED vector would give."""
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * math.asin(min(1.0, math.sqrt(a)))


def target_refusal(params, home_distance_m: float, alt_above_home_m: float, *,
                   max_distance_m: float = MAX_TARGET_DISTANCE_M, max_alt_m: float = MAX_TARGET_ALT_M) -> str | None:
    """Why a destination ``home_distance_m`` (horizontal, m) from home and ``alt_above_home_m`` (m) above it is
    refused, or None: ArduCopter's fence (when ``FENCE_ENABLE``), then the harness's reach limits.

    ``params`` is the vehicle's parameter table (``FENCE_ENABLE``, ``FENCE_TYPE``, ``FENCE_ALT_MAX``,
    ``FENCE_ALT_MIN``, ``FENCE_RADIUS``)."""
    if not (math.isfinite(home_distance_m) and math.isfinite(alt_above_home_m)):
        return "target not finite"
    if params["FENCE_ENABLE"]:
        types = int(params["FENCE_TYPE"])
        if types & _ALT_MAX and alt_above_home_m > params["FENCE_ALT_MAX"]:
            return f"target {alt_above_home_m:.0f} m above home is above the fence (FENCE_ALT_MAX)"
        if types & _ALT_MIN and "FENCE_ALT_MIN" in params and alt_above_home_m < params["FENCE_ALT_MIN"]:
            return f"target {alt_above_home_m:.0f} m above home is below the fence (FENCE_ALT_MIN)"
        if types & _CIRCLE and home_distance_m > params["FENCE_RADIUS"]:
            return f"target {home_distance_m:.0f} m from home is outside the fence (FENCE_RADIUS)"
    if home_distance_m > max_distance_m:
        return f"target {home_distance_m / 1000:.4g} km from home is beyond the harness's {max_distance_m / 1000:g} km"
    if alt_above_home_m > max_alt_m:
        return f"target {alt_above_home_m:.4g} m above home is above the harness's {max_alt_m:g} m ceiling"
    return None


# ------------------------------------------------------------------------------------------------------------
# mission upload (AP_Mission::mavlink_int_to_mission_cmd, ArduCopter 4.6)

# AP_Mission::stored_in_location: the commands whose x, y, z are a location
STORED_IN_LOCATION = frozenset({16, 17, 18, 19, 21, 22, 30, 31, 82, 84, 85, 92, 94, 179, 188, 189, 191, 195, 201,
                                5000, 5001, 5002, 5003, 5004, 5100})
# AP_Mission::sanity_check_params: the params that may be NaN (0-based); inf is never accepted
_NAN_OK = {16: {3}, 17: {3}, 21: {3}, 22: {3}, 84: {3}, 85: {2, 3}}
FRAMES_ABSOLUTE = frozenset({0, 5})  # MAV_FRAME_GLOBAL(_INT): z is AMSL; 3, 6 relative to home; 10, 11 terrain
# MAV_MISSION_RESULT values (common.xml)
MISSION_INVALID_PARAM1, MISSION_INVALID_PARAM5_X, MISSION_INVALID_PARAM6_Y, MISSION_INVALID_PARAM7 = 6, 10, 11, 12


def mission_item_refusal(command: int, frame: int, params: tuple[float, float, float, float], x: int, y: int,
                         z: float, home: tuple[float, float, float], *, reach: bool = True,
                         max_distance_m: float = MAX_TARGET_DISTANCE_M,
                         max_alt_m: float = MAX_TARGET_ALT_M) -> tuple[int, str | None] | None:
    """Why one uploaded mission item (MISSION_ITEM_INT fields: x, y in degE7, z in m) is refused, as
    (MAV_MISSION_RESULT, STATUSTEXT or None), or None when it is accepted.

    ArduCopter 4.6 (``AP_Mission::sanity_check_params``, ``mavlink_int_to_mission_cmd``): an infinite param, or a
    NaN one other than the yaw (param4) of WAYPOINT, LOITER_UNLIM, LAND, TAKEOFF (and param3 of VTOL_LAND), is
    INVALID_PARAMn; for a command stored as a location, a latitude beyond ±90° is INVALID_PARAM5_X, a longitude
    beyond ±180° INVALID_PARAM6_Y, a NaN altitude or one of 83 km or more INVALID_PARAM7. ArduCopter checks no fence
    at upload (the fence acts in flight, as a breach). The harness adds its reach (:func:`target_refusal`'s limits,
    fence aside): a location (not 0, 0: "here") more than ``max_distance_m`` from ``home`` (lat °, lon °, alt m
    AMSL) is INVALID_PARAM5_X, one more than ``max_alt_m`` above it INVALID_PARAM7, each with a STATUSTEXT
    (``reach=False``: item 0, the home a ground station sends, is not held to it)."""
    nan_ok = _NAN_OK.get(command, set())
    for i, v in enumerate(params):
        if math.isinf(v) or (math.isnan(v) and i not in nan_ok):
            return MISSION_INVALID_PARAM1 + i, None
    if command not in STORED_IN_LOCATION:
        return None
    if abs(x) > 900_000_000:
        return MISSION_INVALID_PARAM5_X, None
    if abs(y) > 1_800_000_000:
        return MISSION_INVALID_PARAM6_Y, None
    if math.isnan(z) or abs(z) >= LOCATION_ALT_MAX_M:
        return MISSION_INVALID_PARAM7, None
    if not reach or (x == 0 and y == 0):
        return None
    d = distance_m(home[0], home[1], x / 1e7, y / 1e7)
    if d > max_distance_m:
        return MISSION_INVALID_PARAM5_X, f"Mission: item {d / 1000:.4g} km from home > {max_distance_m / 1000:g} km"
    above = z - home[2] if frame in FRAMES_ABSOLUTE else z
    if above > max_alt_m:
        return MISSION_INVALID_PARAM7, f"Mission: item {above:.4g} m above home > {max_alt_m:g} m"
    return None
