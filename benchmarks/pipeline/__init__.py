"""Throughput of ``permo perceive`` on a folder (``permo bench perceive-folder``)."""
