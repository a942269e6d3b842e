"""Pipelines over whole takes: videos → detection → solve → figures (:mod:`.video`)."""
