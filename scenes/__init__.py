"""Scenes: traffic-scene export (USD, glTF, OpenSCENARIO), Blender import, rerun logging and the CLIs."""
