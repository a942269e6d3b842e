"""From a Session to a GTSAM factor graph: keys, initialisation, the problem builder."""
