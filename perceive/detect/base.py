"""The detector interface, its configuration and the tile layout.

A detector turns one RGB image into 2D vehicle boxes (:class:`core.types.Detection`). Backends
(``ssd-mobilenet``, ``gt``) share the :class:`Detector` protocol and are built by
:func:`perceive.detect.make_detector`.

Tiling
------
SSD-MobileNet-v2 sees its input at 300x300; a car 36x22 px in a 1242x375 KITTI frame shrinks to
9x18 px in a plain resize and is often missed. The detector therefore runs *passes*:

* a whole-image pass resized to ``full_input`` (width, height). The network is fully convolutional
  and its prior boxes are laid out on the actual input size, so a wide input (e.g. 1000x300 for a
  1242x375 frame) is one forward that behaves like several seamless 300x300 tiles;
* optionally ``tile_columns`` square tiles of side ``tile_side_frac * image height`` centred on
  the horizon band (``tile_center_frac``), spread evenly over the full width with overlap, each
  resized to ``tile_input`` and batched through one forward.

Detections of all passes are merged with class-aware NMS; a tile box that touches an internal tile
border (a car cut by the tile) is dropped when a larger detection from another pass covers it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from core.types import Detection

COCO_VEHICLE_CLASSES: tuple[tuple[int, str], ...] = ((3, "car"), (6, "bus"), (8, "truck"))
"""COCO class ids of the TF model-zoo graphs (1-based, 0 = background) -> our vehicle labels."""


@dataclass(frozen=True)
class DetectorConfig:
    """How the ``ssd-mobilenet`` detector is run. Pixel quantities are in the original image unless said
    otherwise."""

    backend: str = field(default="ssd-mobilenet", init=False)
    """The backend these settings are for (fixed: not a choice, it names the value's kind in a
    serialised configuration)."""

    score_threshold: float = 0.25
    """Keep detections with a score >= this, in [0, 1]."""
    nms_iou: float = 0.5
    """Class-aware NMS: a box overlapping a higher-scoring box of the same label by IoU > this is dropped."""
    cross_class_iou: float = 0.7
    """A box overlapping a higher-scoring box of another label by IoU > this is dropped (one vehicle
    reported as both car and truck)."""
    full_input: tuple[int, int] | None = (300, 300)
    """Network input (width, height) of the whole-image pass, pixels; None skips that pass."""
    full_pixels: int | None = None
    """If set, the whole-image pass keeps the image's aspect ratio with about this many input pixels
    (rounded up to multiples of 16, the stride of the first detection layer: 300_000 gives 1008x304
    for a 1242x375 KITTI frame) and ``full_input`` is not used."""
    tile_columns: int = 0
    """Number of square tiles across the image width (0: no tiles)."""
    tile_side_frac: float = 1.0
    """Tile side as a fraction of the image height (clamped to the image width)."""
    tile_center_frac: float = 0.5
    """Vertical centre of the tile band as a fraction of the image height (about the horizon)."""
    tile_span_frac: float = 1.0
    """Fraction of the image width the row of tiles spans, centred (distant cars gather near the
    vanishing point, so a row narrower than the image is often enough); the tiles overlap evenly, and the
    span shrinks to ``tile_columns`` tile sides if it is wider, so there are no gaps."""
    tile_input: int = 300
    """Network input side of a tile, pixels (tiles are resized to tile_input x tile_input)."""
    tile_score_threshold: float | None = None
    """Keep tile boxes with a score >= this (None: ``score_threshold``): zoomed-in tiles see more
    car-like clutter than the whole-image pass, so they may be held to a higher score."""
    tile_max_box_frac: float = 1.0
    """Tile boxes taller than this fraction of the tile side are dropped: with zoomed-in tiles a large
    car is the whole-image pass's business, and a zoomed tile mostly sees parts of it as false cars."""
    border_margin_px: float = 3.0
    """A tile box within this distance of an internal tile border counts as cut by the border."""
    class_map: tuple[tuple[int, str], ...] = COCO_VEHICLE_CLASSES
    """(network class id, label) pairs kept; other classes are discarded."""
    min_box_px: float = 6.0
    """Drop boxes whose width or height is below this, pixels."""
    max_detections: int = 100
    """Keep at most this many detections per image (highest scores first)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in [0, 1], got {self.score_threshold}")
        if not 0.0 < self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou must be in (0, 1], got {self.nms_iou}")
        if self.full_input is None and self.full_pixels is None and self.tile_columns <= 0:
            raise ValueError("a detector config needs a whole-image pass or tiles")
        if self.tile_columns < 0 or self.tile_side_frac <= 0 or self.tile_input < 32:
            raise ValueError("tile_columns >= 0, tile_side_frac > 0 and tile_input >= 32 are required")
        if self.tile_score_threshold is not None and not 0.0 <= self.tile_score_threshold <= 1.0:
            raise ValueError(f"tile_score_threshold must be in [0, 1], got {self.tile_score_threshold}")
        if not 0.0 < self.tile_max_box_frac <= 1.0:
            raise ValueError(f"tile_max_box_frac must be in (0, 1], got {self.tile_max_box_frac}")
        if not 0.0 < self.tile_span_frac <= 1.0:
            raise ValueError(f"tile_span_frac must be in (0, 1], got {self.tile_span_frac}")
        if self.full_input is not None:
            object.__setattr__(self, "full_input", (int(self.full_input[0]), int(self.full_input[1])))
        object.__setattr__(self, "class_map", tuple((int(i), str(n)) for i, n in self.class_map))


    def full_pass_size(self, width: int, height: int) -> tuple[int, int] | None:
        """Network input (width, height) of the whole-image pass for an image of this size, or None."""
        if self.full_pixels is not None:
            s = np.sqrt(self.full_pixels / float(width * height))
            return (max(32, 16 * int(np.ceil(width * s / 16))), max(32, 16 * int(np.ceil(height * s / 16))))
        return self.full_input


FAST = DetectorConfig(full_input=(300, 300), tile_columns=0)
"""One 300x300 forward of the whole image (about 70 ms on 2 cores); misses small distant cars."""

DEFAULT = DetectorConfig(full_input=None, full_pixels=300_000, tile_columns=0)
"""One wide whole-image pass at the image's aspect ratio, about 300k input pixels (1008x304 for KITTI):
it acts as seamless 300x300 tiles at 0.81x scale in a single forward, about 2.6x the time of FAST
(~0.2 s per KITTI frame on 2 idle cores, inside the 0.25 s budget). On the 10 KITTI frames it found
12/12 moderate and 19/21 of all Cars (FAST: 7/12 and 12/21), with fewer false positives than TILED.
"""

TILED = DetectorConfig(full_input=(300, 300), tile_columns=3, tile_side_frac=0.8, tile_span_frac=0.7)
"""A 300x300 whole-image pass plus three 0.8H square tiles across the central 70% of the width on the
horizon band (4 forwards, ~30 px overlap, ~3.8x the time of FAST): on the 10 KITTI frames it found as
many moderate Cars as DEFAULT (12/12), one fewer of all Cars and twice the false positives."""

MULTISCALE = DetectorConfig(full_input=None, full_pixels=300_000, tile_columns=7, tile_side_frac=0.4,
                            tile_span_frac=0.7, tile_max_box_frac=0.4, tile_score_threshold=0.35)
"""DEFAULT's wide pass plus a 2x zoom of the horizon band: seven 0.4H square tiles (150 px for KITTI,
resized to 300) across the central 70% of the width, overlapping by about 30 px, keeping only tile
boxes up to 0.4 of the tile side (60 px; larger cars are the wide pass's) and scored at least 0.35
(the tiles see more car-like clutter; 0.5 halves the false positives again but loses the weaker
20-px cars). A 20-px car becomes 40 px
in a tile, which the SSD sees; the wide pass shrinks it to 16 px (a rendered 20-px car pasted at five
places on the horizon: found at 5 of 5, DEFAULT 2 of 5). On the 10 KITTI frames it finds the same
Cars as DEFAULT (12/12 moderate, 19/21 all: the two it misses are cars hidden behind others, scored
0.1-0.14 at any scale), with tighter boxes (median IoU of matches 0.81 against 0.76 moderate, 0.80
against 0.75 all), more false positives (19 against 13; 26 with the tiles at the 0.25 threshold)
and about 3.5x the time (8 forwards).
So it is not the default."""

PRESETS: dict[str, DetectorConfig] = {"default": DEFAULT, "fast": FAST, "tiled": TILED, "multiscale": MULTISCALE}
"""Named settings of the ``ssd-mobilenet`` backend (``--preset`` of ``permo detect``)."""


@dataclass(frozen=True)
class GtBoxes:
    """Detection by the ``gt`` backend: the boxes of KITTI-format label files (for evaluating the later
    stages without detector errors). It has no settings; the label folder is input data, given with
    the frames (``labels=`` of :class:`perceive.pipeline.Perceiver` and :func:`scenes.capture.capture`)."""

    backend: str = field(default="gt", init=False)
    """The backend (fixed), as in :class:`DetectorConfig`."""


DetectSettings = DetectorConfig | GtBoxes
"""How vehicles are detected: ``ssd-mobilenet`` with its settings, or the label boxes (``gt``)."""


def tile_boxes(width: int, height: int, config: DetectorConfig) -> np.ndarray:
    """(T, 4) int32 tile rectangles (x1, y1, x2, y2), exclusive x2/y2, for an image of this size.

    Tiles are squares of side ``tile_side_frac * height`` (at most ``width`` and ``height``) on the
    band centred at ``tile_center_frac * height``, spread evenly over the centred span of
    ``tile_span_frac * width`` (at least one tile side wide, at most ``tile_columns`` sides so the tiles
    never leave gaps), first tile at its left end, last at its right.
    """
    n = config.tile_columns
    if n <= 0:
        return np.zeros((0, 4), np.int32)
    side = round(min(config.tile_side_frac * height, width, height))
    side = max(side, 1)
    cy = config.tile_center_frac * height
    y1 = round(np.clip(cy - side / 2, 0, height - side))
    span = min(max(config.tile_span_frac * width, side), width, n * side)  # never leave gaps
    left = (width - span) / 2
    if n == 1:
        xs = [round((width - side) / 2)]
    else:
        xs = [round(left + i * (span - side) / (n - 1)) for i in range(n)]
    return np.array([[x, y1, x + side, y1 + side] for x in xs], np.int32)


@runtime_checkable
class Detector(Protocol):
    """A 2D vehicle detector."""

    name: str
    """Backend name ('ssd-mobilenet', 'gt', ...), written into each Detection."""

    def detect(self, image_rgb: np.ndarray, frame_id: str | None = None) -> list[Detection]:
        """Vehicle boxes in an (H, W, 3) uint8 RGB image, highest score first.

        ``frame_id`` names the image (e.g. the KITTI stem '000001'); only the ``gt`` backend needs it.
        """
        ...
