"""Analysis of runs and recordings."""
