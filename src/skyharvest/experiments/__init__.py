"""Experiments at scale: sweeps over scenarios x methods x seeds, reports, and the paper's comparison."""
