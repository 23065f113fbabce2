"""The rendering layer: OSMesa triangle-id rasteriser (:mod:`perceive.render.raster`) and exact
per-pixel scene geometry (:mod:`perceive.render.scene`), shared by the synthetic data, the texture
code and the scene previews."""
