"""Altimeters: the beams from the vehicle's reference point whose ranges give the recorded altitude.

Two models, by name (:data:`ALTIMETERS`):

* ``"vertical"``: one beam straight down the local vertical, whatever the
  attitude: the altitude is the vertical range from the reference point to
  the seafloor;
* ``"dvl"``: a 4-beam Janus Doppler velocity log fixed to the body at the
  reference point, beams :data:`DVL_BEAM_ANGLE_DEG` from the body's down axis
  at the azimuths :data:`DVL_BEAMS`; its altitude is the mean of the four
  slant ranges times ``cos`` of the beam angle (as DVLs report it, without
  attitude correction).

:func:`beam_directions` gives the beams' NED directions per frame, and
:func:`altitude_reading` turns the beams' slant ranges into the altitude the
instrument reports. Both the synthetic surveys (:mod:`lsgis.testing.synth`)
and the DEM-referenced vehicle depth of ``lsgis cog --dem`` use them, so the
two model the same instrument.
"""

from __future__ import annotations

import math

import numpy as np

from lsgis.core.geometry import rotation_body_to_ned
from lsgis.errors import OptionError

#: Angle of each DVL beam from the body's down axis, degrees.
DVL_BEAM_ANGLE_DEG = 30.0
#: Azimuths of the DVL beams in the body frame, degrees clockwise from forward (toward starboard).
DVL_BEAMS = (45.0, 135.0, 225.0, 315.0)


def _dvl_beams() -> np.ndarray:
    tilt = math.radians(DVL_BEAM_ANGLE_DEG)
    az = np.radians(DVL_BEAMS)
    return np.column_stack([math.sin(tilt) * np.cos(az), math.sin(tilt) * np.sin(az),
                            np.full(len(az), math.cos(tilt))])


def _frozen(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    a.setflags(write=False)
    return a


#: Unit beam directions (k, 3) of each altimeter, axes forward, starboard, down: in the body frame,
#: except for the altimeters of :data:`LEVELLED`, whose beams are in the local level frame.
ALTIMETERS = {
    "vertical": _frozen([[0.0, 0.0, 1.0]]),
    "dvl": _frozen(_dvl_beams()),
}
#: Altimeters whose beams stay level whatever the attitude (only the heading turns them; a vertical
#: beam does not turn at all).
LEVELLED = frozenset({"vertical"})


def _beams(name: str) -> np.ndarray:
    try:
        return ALTIMETERS[name]
    except (KeyError, TypeError):
        raise OptionError("altimeter", f"{name!r} is not one of {', '.join(ALTIMETERS)}") from None


def beam_directions(name: str, heading, pitch, roll) -> np.ndarray:
    """NED unit directions of an altimeter's beams at each pose.

    Parameters
    ----------
    name : str
        A key of :data:`ALTIMETERS`.
    heading, pitch, roll : array_like, radians
        The vehicle's attitude, shape (N,) (or scalars), as in
        :func:`lsgis.core.geometry.rotation_body_to_ned`.

    Returns
    -------
    ndarray, shape (N, k, 3)
        North, east, down components of each frame's ``k`` beams.

    Raises
    ------
    OptionError
        An unknown altimeter (naming ``altimeter``).

    Examples
    --------
    >>> d = beam_directions("dvl", 0.0, 0.0, 0.0)[0, 0]   # level, heading north: forward-starboard beam
    >>> np.round(d, 4) + 0.0
    array([0.3536, 0.3536, 0.866 ])
    """
    beams = _beams(name)
    if name in LEVELLED:
        pitch, roll = np.zeros_like(np.asarray(pitch, dtype=float)), np.zeros_like(np.asarray(roll, dtype=float))
    R = rotation_body_to_ned(heading, pitch, roll)
    return np.einsum("nij,kj->nki", R, beams)


def altitude_reading(name: str, ranges) -> np.ndarray:
    """The altitude an altimeter reports from its beams' slant ranges.

    The mean over the beams of each slant range times the cosine of the
    beam's angle from the instrument's down axis (the ``down`` component of
    :data:`ALTIMETERS`): the vertical range for ``"vertical"``, the mean
    slant range times ``cos(DVL_BEAM_ANGLE_DEG)`` for ``"dvl"``.

    Parameters
    ----------
    name : str
        A key of :data:`ALTIMETERS`.
    ranges : array_like, shape (N, k)
        Slant range of each frame's beams to the seafloor, m.

    Returns
    -------
    ndarray, shape (N,)

    Examples
    --------
    >>> float(altitude_reading("dvl", [[2.0, 2.0, 2.0, 2.0]])[0])   # 2 m slant at 30°: sqrt(3) m
    1.7320508075688774
    """
    beams = _beams(name)
    ranges = np.asarray(ranges, dtype=float)
    if ranges.ndim != 2 or ranges.shape[1] != len(beams):
        raise OptionError("altimeter", f"{name} has {len(beams)} beams; got ranges of shape {ranges.shape}")
    return (ranges * beams[:, 2]).mean(axis=1)
