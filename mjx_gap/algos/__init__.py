"""Learning algorithms: one folder per algorithm."""
