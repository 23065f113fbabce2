"""Benchmark metrics of the perception stages (paper appendix C). Pure functions, numpy only, no torch.

- :mod:`.a3dp`: ApolloCar3D A3DP-Abs / A3DP-Rel (mean, c-l, c-s) as the ApolloScape dataset-api.
- :mod:`.silhouette`: exact small rasteriser and mean silhouette IoU (shape similarity of meshes).
- :mod:`.kitti3d`: KITTI AP2D / AP_BEV / AP3D / AOS, R40 and R11, as the KITTI devkit.
- :mod:`.masks`: COCO mask mAP / AP50 / AP75 through pycocotools.
- :mod:`.shape_metrics`: width / height / length errors and mesh-to-mesh distance.
"""
