"""2D detection AP (KITTI R40) of the detectors, ``permo eval detect``."""
