"""Functional metrics (torchmetrics' ``functional/`` split): stateless functions on whole maps.

The ``torchmetrics`` classes of ``src.models.metrics`` accumulate the same ``_*_update``
statistics across batches; ``src.reconstruct`` calls the functions on one scan.
"""

from .phase import ACCURATE_TOLERANCE, accurate_coverage, accurate_points, coverage, phase_aae, reference_points

__all__ = ["ACCURATE_TOLERANCE", "accurate_coverage", "accurate_points", "coverage", "phase_aae", "reference_points"]
