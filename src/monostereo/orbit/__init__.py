"""Trajectories and attitude: two-body motion, SGP4, tabulated ephemerides, relative motion.

Convention: SI (m, m/s, s, rad); inertial states are centred on the body; attitudes are
R_object_from_camera in the body-fixed frame (see :mod:`monostereo.orbit.attitude`).
"""

from monostereo.orbit.attitude import (
    LAWS,
    AttitudeTable,
    attitude,
    inertial_attitude,
    nadir_attitude,
    slerp,
    velocity_attitude,
)
from monostereo.orbit.ephemeris import Ephemeris
from monostereo.geometry.kepler import (
    KeplerElements,
    elements_from_state,
    orbital_period,
    propagate_kepler,
    state_from_elements,
    stumpff_c,
    stumpff_s,
)
from monostereo.orbit.relative import (
    fixed_from_inertial_state,
    fixed_trajectory_kepler,
    inertial_from_fixed_state,
)
from monostereo.orbit.sgp4_orbit import (
    R_fixed_from_teme,
    Sgp4Orbit,
    gmst_rad,
    seconds_since_j2000,
    sgp4_ecef,
    sgp4_teme,
)

__all__ = [
    "Ephemeris",
    "fixed_from_inertial_state",
    "fixed_trajectory_kepler",
    "inertial_from_fixed_state",
    "R_fixed_from_teme",
    "Sgp4Orbit",
    "gmst_rad",
    "sgp4_ecef",
    "sgp4_teme",
    "seconds_since_j2000",
    "LAWS",
    "AttitudeTable",
    "attitude",
    "inertial_attitude",
    "nadir_attitude",
    "slerp",
    "velocity_attitude",
    "KeplerElements",
    "elements_from_state",
    "orbital_period",
    "propagate_kepler",
    "state_from_elements",
    "stumpff_c",
    "stumpff_s",
]
