"""Sub-commands of the ``energympc`` CLI, one module each (discovered by :mod:`energympc.cli`).

A module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``; optional
``NAME`` overrides the command name (default: module name with ``_`` -> ``-``). Keep heavy imports
inside ``run`` so that ``energympc --help`` stays fast.
"""
