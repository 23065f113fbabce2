"""``permo eval`` commands of the perception stages (docs/design.md#metrics; the metrics are
:mod:`benchmarks.metrics`, the file formats :mod:`perceive.formats`)."""
