"""Scoring a predictor: evaluation over windows (``evaluation``), error breakdowns and the fusion
analysis (``analysis``) and figures (``plotting``, with the ``plot`` extra)."""
