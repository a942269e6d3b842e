"""Custom GTSAM factors of trophies_graph (depends on gtsam and numpy only, never on trophies_graph).

- :mod:`factors.jacobians`: the one shape-checked way a callback hands Jacobians to gtsam.
- :mod:`factors.robust`: robust losses as residual transforms (error = Σ ρ).
- :mod:`factors.reprojection`: one factor for many 2D observations of one state (a person in a
  frame seen by all cameras), the geometry supplied by an injected projector.
- :mod:`factors.smoothness`: constant-velocity (second-difference) priors for poses and vectors.
- :mod:`factors.limits`: one-sided (hinge) bounds on vector components.
- :mod:`factors.displacement`: weighted displacement of injected points between two states.
- :mod:`factors.alignment`: Sim(3) source frames (poses, scaled relative poses), log depth.
- :mod:`factors.plane`: contact and penetration against an ``OrientedPlane3``, normal prior.
"""
