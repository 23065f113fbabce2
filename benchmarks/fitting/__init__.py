"""3D fitting on synthetic frames with the label oracle (``permo eval fit``, ``permo bench fit``)."""
