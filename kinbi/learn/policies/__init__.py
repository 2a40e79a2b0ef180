"""Generative action-chunk policies."""
