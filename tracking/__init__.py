"""Tracking: links per-frame vehicle fits into world-frame tracks, fuses shape and texture
(docs/design.md#tracking)."""
