"""Perception: frames and cameras, the deformable vehicle model, synthetic data, the PerMO network,
pose/shape fitting, texture and evaluation. The only package that may import torch (lazily)."""

import os as _os

# FFmpeg inside OpenCV prints its own diagnostics ("moov atom not found") on stderr; the product
# reports decoding problems itself in one line, so keep FFmpeg quiet unless the user asked otherwise.
_os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
