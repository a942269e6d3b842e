"""Custom GTSAM factors of trophies_graph (depends on gtsam and numpy only, never on trophies_graph)."""
