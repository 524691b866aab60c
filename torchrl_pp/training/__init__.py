"""Self-supervised training (the paper's §III-E): the run itself (:mod:`.trainer`: ``train`` and ``resume``,
the collection loop, the gradient steps, the offline phase and the final evaluation), the collector that restarts
failed workers (:mod:`.collection`), the object-count curriculum as an env transform (:mod:`.curriculum`), and the
selection of the best checkpoint by its placement error (:mod:`.model_selection`).
"""
from torchrl_pp.training.collection import RestartingCollector
from torchrl_pp.training.curriculum import CurriculumTransform, Stage, stage_at
from torchrl_pp.training.model_selection import (
    BEST_MODEL_FILE,
    BEST_OFFLINE_MODEL_FILE,
    SELECTION_SEED,
    BestModelSelector,
)
from torchrl_pp.training.trainer import check_run_config, make_env, net_config, resume, train

__all__ = [
    "train", "resume", "check_run_config", "make_env", "net_config",
    "RestartingCollector", "CurriculumTransform", "Stage", "stage_at",
    "BestModelSelector", "BEST_MODEL_FILE", "BEST_OFFLINE_MODEL_FILE", "SELECTION_SEED",
]
