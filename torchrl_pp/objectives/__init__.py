"""The training objective: the paper's loss over a batch of samples (:class:`PickPlaceLoss`: binary
cross-entropy of the grasp and place rewards plus the NCE terms with eq. 1's ``-log p(i)`` correction).
"""
from torchrl_pp.objectives.loss import DEFAULT_LR, PickPlaceLoss, nce_logits

__all__ = ["PickPlaceLoss", "DEFAULT_LR", "nce_logits"]
