"""From an initialised session to a GTSAM factor graph: the factor groups (:mod:`.groups`, :mod:`.contact`, :mod:`.world`), the batched projector, the problem builder."""
