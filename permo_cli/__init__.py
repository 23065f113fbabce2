"""The command-line layer: argparse trees and entry points only, over the library functions of the
product (perceive, tracking, assets_out, scenes) and of the measurement (benchmarks).

:mod:`permo_cli.main` holds the static command tree of ``permo`` and the ``permo-capture`` entry point;
one module per command group; :mod:`permo_cli.common` the shared argument groups and the error boundary.
Nothing outside this package imports it (tests/test_import_direction.py).
"""
