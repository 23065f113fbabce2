"""perceive.formats."""
