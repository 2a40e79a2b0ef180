"""Learning from demonstrations: training windows, normalisation (policies follow)."""
