"""Throughput of the synthetic data generator (``permo bench synth``)."""
