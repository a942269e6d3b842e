"""Runs over whole takes: a session streamed through the online estimator (:mod:`.online`)."""
