"""The evaluation suite (the paper's §IV in simulation): ``torchrl-pp eval`` runs it (:mod:`.suite`:
:func:`evaluate_model` and the command), one experiment per module, and writes the report.

* :mod:`~torchrl_pp.eval.suite`: the suite and the ``eval`` command, its counts and the report's next steps.
* :mod:`~torchrl_pp.eval.placement`: placement error (§IV-B, Fig. 5), ground truth and images.
* :mod:`~torchrl_pp.eval.selection`: 1-of-5 selection (§IV-D, Fig. 7) and the template-matching baseline.
* :mod:`~torchrl_pp.eval.insertion`: peg insertion (§IV-C, Table I).
* :mod:`~torchrl_pp.eval.multistep`: one multi-object goal and a sequence of goals (§IV-E, Fig. 8).
* :mod:`~torchrl_pp.eval.report`: the Markdown report and the charts.
* :mod:`~torchrl_pp.eval.common`: statistics, the compared systems, pictures, logging.
"""
from torchrl_pp.eval.common import System, make_systems
from torchrl_pp.eval.insertion import insertion_experiment, insertion_tolerance
from torchrl_pp.eval.multistep import multistep_experiment, sequence_experiment
from torchrl_pp.eval.placement import placement_experiment, run_placement
from torchrl_pp.eval.report import report_markdown
from torchrl_pp.eval.selection import selection_experiment
from torchrl_pp.eval.suite import (
    EXPERIMENTS,
    FULL_COUNTS,
    QUICK_COUNTS,
    evaluate_cli,
    evaluate_model,
    next_steps,
    resolve_profile,
)

__all__ = [
    "evaluate_model", "evaluate_cli", "resolve_profile", "next_steps", "EXPERIMENTS", "FULL_COUNTS", "QUICK_COUNTS",
    "placement_experiment", "run_placement", "selection_experiment", "insertion_experiment", "insertion_tolerance",
    "multistep_experiment", "sequence_experiment", "report_markdown", "System", "make_systems",
]
