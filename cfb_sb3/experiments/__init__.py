"""Experiment runners that reproduce the paper\x27s figures."""
