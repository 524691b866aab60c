"""The command line: ``torchrl-pp`` and ``python -m torchrl_pp`` (:func:`main` in :mod:`.commands`: train, resume,
eval, infer, demo, curves, audit, recipes, models), and the ``infer`` command on saved heightmaps
(:mod:`.infer`). Only :func:`main` is imported here: each command imports what it needs when it runs, so that a
bad recipe or override fails before torch loads.
"""
from torchrl_pp.cli.commands import main

__all__ = ["main"]
