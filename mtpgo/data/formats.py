"""The highD and rounD file layouts: the contract between the readers and anything that writes recordings.

Each recording ``NN`` (two digits in the provider's files, any integer accepted) is three CSV files plus a
background image, in the folder the provider ships (``DIR`` or ``DIR/data``):

- ``NN_tracks.csv``: one row per track and frame;
- ``NN_tracksMeta.csv``: one row per track;
- ``NN_recordingMeta.csv``: one row;
- ``NN_highway.png`` (highD) or ``NN_background.png`` (rounD).

``COLUMNS`` lists every column of the provider's layout in file order (what a writer should emit);
``REQUIRED`` names the columns this package reads and their types (what a reader insists on; each data
set's :class:`~mtpgo.datasets.DatasetSpec` holds them). Units are
SI. highD: ``x, y`` are the upper-left corner of the bounding box in the image frame (y down), ``width``
is the length along x and ``height`` the width, velocities and accelerations are in the image frame,
frames count from 1, ``drivingDirection`` 1 = upper road moving -x, 2 = lower road moving +x, lane
markings are image-frame y values joined by ``;``. rounD: ``xCenter, yCenter`` are the box centre in a
local metric frame with y up, ``heading`` is in degrees counter-clockwise from +x, frames count from 0.
"""

from __future__ import annotations

from typing import Final

from mtpgo.datasets import Columns, ColumnType, LiveMapping, per_dataset

__all__ = [
    "BACKGROUND_SUFFIX",
    "COLUMNS",
    "FILE_KINDS",
    "FILE_SUFFIX",
    "REQUIRED",
    "VEHICLE_CLASSES",
    "ColumnType",
]

FILE_KINDS: Final[tuple[str, ...]] = ("tracks", "tracksMeta", "recordingMeta")
FILE_SUFFIX: Final[dict[str, str]] = {kind: f"_{kind}.csv" for kind in FILE_KINDS}
BACKGROUND_SUFFIX: Final[LiveMapping[str, tuple[str, ...]]] = per_dataset(lambda d: d.background)

COLUMNS: Final[dict[str, dict[str, tuple[str, ...]]]] = {
    "highd": {
        "tracks": (
            "frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration",
            "yAcceleration", "frontSightDistance", "backSightDistance", "dhw", "thw", "ttc",
            "precedingXVelocity", "precedingId", "followingId", "leftPrecedingId", "leftAlongsideId",
            "leftFollowingId", "rightPrecedingId", "rightAlongsideId", "rightFollowingId", "laneId",
        ),
        "tracksMeta": (
            "id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class",
            "drivingDirection", "traveledDistance", "minXVelocity", "maxXVelocity", "meanXVelocity",
            "minDHW", "minTHW", "minTTC", "numLaneChanges",
        ),
        "recordingMeta": (
            "id", "frameRate", "locationId", "speedLimit", "month", "weekDay", "startTime", "duration",
            "totalDrivenDistance", "totalDrivenTime", "numVehicles", "numCars", "numTrucks",
            "upperLaneMarkings", "lowerLaneMarkings",
        ),
    },
    "round": {
        "tracks": (
            "recordingId", "trackId", "frame", "trackLifetime", "xCenter", "yCenter", "heading", "width",
            "length", "xVelocity", "yVelocity", "xAcceleration", "yAcceleration", "lonVelocity",
            "latVelocity", "lonAcceleration", "latAcceleration",
        ),
        "tracksMeta": (
            "recordingId", "trackId", "initialFrame", "finalFrame", "numFrames", "width", "length", "class",
        ),
        "recordingMeta": (
            "recordingId", "locationId", "frameRate", "speedLimit", "weekday", "startTime", "duration",
            "numTracks", "numVehicles", "numVRUs", "latLocation", "lonLocation", "xUtmOrigin",
            "yUtmOrigin", "orthoPxToMeter",
        ),
    },
}  # fmt: skip

# the columns each data set's reader needs: its registry row's (mtpgo.datasets.DatasetSpec.columns)
REQUIRED: Final[LiveMapping[str, Columns]] = per_dataset(lambda d: d.columns)

# Classes that may be prediction targets (vulnerable road users are neighbours only).
VEHICLE_CLASSES: Final[tuple[str, ...]] = ("car", "van", "truck", "bus", "trailer", "motorcycle")
