"""Evaluation: reconstruction and generation scores for box hierarchies (``metrics``)."""
