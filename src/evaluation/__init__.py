"""Whole-pipeline evaluation: restore, decode, depth and metrics on full test scenes (the layer between models and the entry points)."""
