"""Solvers: batch smoothing (LM / Dogleg); online iSAM2 comes next."""
