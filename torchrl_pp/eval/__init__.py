"""The evaluation suite (the paper's §IV in simulation), one experiment per module.

* :mod:`~torchrl_pp.eval.placement`: placement error (§IV-B, Fig. 5), ground truth and images.
* :mod:`~torchrl_pp.eval.selection`: 1-of-5 selection (§IV-D, Fig. 7) and the template-matching baseline.
* :mod:`~torchrl_pp.eval.insertion`: peg insertion (§IV-C, Table I).
* :mod:`~torchrl_pp.eval.multistep`: one multi-object goal and a sequence of goals (§IV-E, Fig. 8).
* :mod:`~torchrl_pp.eval.report`: the Markdown report and the charts.
* :mod:`~torchrl_pp.eval.common`: statistics, the compared systems, pictures, logging.

:func:`torchrl_pp.evaluate.evaluate_model` runs them all.
"""
