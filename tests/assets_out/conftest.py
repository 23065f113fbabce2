"""The exporter fixtures live in tests/scenes/export_fixtures.py (shared by both test folders)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
