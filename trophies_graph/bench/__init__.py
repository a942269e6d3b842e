"""Benchmarks: each module exposes ``run(quick: bool) -> dict`` and ``format_table(dict) -> str``
(``trophies-graph bench NAME [--json PATH]``)."""
