"""The whole capture measured: ``permo eval capture`` and ``permo bench capture``."""
