"""The distribution's one base class of errors raised on purpose, at the bottom of the house.

``factors`` is the leaf package (gtsam + numpy only), so the base class every error of the
library derives from lives here; ``trophies_graph.errors`` builds the rest of the hierarchy on it.
"""


class TrophiesGraphError(Exception):
    """Base class of every error this library (``trophies_graph`` and ``factors``) raises on purpose."""


class FactorShapeError(TrophiesGraphError, ValueError):
    """A factor's inputs or a callback's residual / Jacobian have the wrong shape or value (caught
    before gtsam sees them)."""
