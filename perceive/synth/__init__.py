"""Synthetic 2D/3D dense-mapping data (paper §5). Layout documentation: filled in below."""

LAYOUT_VERSION = "permo-synth/1"
