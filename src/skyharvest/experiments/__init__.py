"""Experiments at scale: sweeps over scenarios x methods x seeds, reports, and the paper's comparison.

Layers, each importing only those below it: ``run`` (one run: ``RunSpec``, ``run_one``) <- ``ray_backend``
<- ``backends`` (local and Ray, one ``map`` call) <- ``sweep`` (the sweep directory and its one progress loop)
<- ``reproduce``.
"""
