"""Measurement, apart from the product: metrics, evaluation drivers, benchmarks and scripted scenarios.

The product packages (perceive, tracking, assets_out, scenes) never import this package (checked by
tests/test_import_direction.py); it imports them. One subpackage per product area:

- :mod:`benchmarks.metrics`: the benchmark metrics (A3DP, KITTI 3D AP/AOS, COCO mask AP, shape errors);
- :mod:`benchmarks.detect`, :mod:`benchmarks.fitting`, :mod:`benchmarks.network`,
  :mod:`benchmarks.texture`, :mod:`benchmarks.synth`: evaluation drivers and throughput benchmarks of
  the perception stages (with the label oracle that stands in for the network);
- :mod:`benchmarks.tracking`: MOTA/IDF1/HOTA, scripted traffic scenarios, the KITTI tracking benchmark;
- :mod:`benchmarks.capture`: the whole capture on synthetic clips and KITTI tracking sequences;
- :mod:`benchmarks.basis`: the leave-out error of a CAD shape basis.

Each command's driver takes a frozen job dataclass (``EvalFitJob``, ``CaptureBenchJob``, ...) that
the command line makes from its arguments; nothing here sees ``argparse``.
"""
