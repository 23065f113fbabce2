"""The floor under every stage: the stage-boundary types and their conventions (``types``), geometry
(``geometry``: rigid transforms, rotations, box IoU; ``road``: the camera over the road plane),
cameras and media (``camera``, ``frames``), files (``fsio``), errors and logging. Imports nothing of
the project; numpy only, no torch."""

import os as _os

# FFmpeg inside OpenCV prints its own diagnostics ("moov atom not found") on stderr; the product
# reports decoding problems itself in one line, so keep FFmpeg quiet unless the user asked otherwise.
_os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
