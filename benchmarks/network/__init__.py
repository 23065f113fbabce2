"""Dense head evaluation (``permo eval dense``), the label oracle, ``permo bench network``."""
