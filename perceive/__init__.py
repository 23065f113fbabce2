"""Perception of one frame: detection, the deformable vehicle model, the PerMO dense network,
pose/shape fitting and texture. The only product package that may import torch (lazily)."""
