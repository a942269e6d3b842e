"""The command-line commands that belong to no lower room: ``solve``, ``synth``, ``eval``,
``demo``, ``batch``, ``online`` and ``bench`` (one module each, with ``add_arguments(parser)`` and
``run(args)``; :mod:`trophies_graph.cli` loads only the one asked for)."""
