"""Lane-line measurement against synthetic clips with known roads (``permo eval lanes``)."""
