"""Solvers: batch smoothing (LM / Dogleg, :mod:`.batch`), online iSAM2 (:mod:`.online`), covariances (:mod:`.marginals`); they optimise a problem the graph layer builds."""
