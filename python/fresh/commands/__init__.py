"""Sub-commands of the ``fresh`` command line, one module each.

Each module defines ``NAME`` (the sub-command), ``HELP`` (one line) and
``register(parser)`` which adds its arguments and sets ``func`` to the function that
runs it and returns the exit code. :mod:`fresh.cli` imports them by the names below.
"""

MODULES = ["bench", "calibrate", "dataset", "demo", "eval", "run", "synth", "train"]
