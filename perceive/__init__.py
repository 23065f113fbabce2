"""Perception: frames and cameras, the deformable vehicle model, synthetic data, the PerMO network,
pose/shape fitting, texture and evaluation. The only package that may import torch (lazily)."""
