"""What a run and a model are told, checked in one place and free of torch: the recipes (:mod:`.recipe`,
dataclasses of every training field, loaded from the shipped YAML files or a user's with dotted overrides) and the
profiles (:mod:`.profile`: how a trained model acts and what the cell does, shipped in ``profiles/*.yaml``).
"""
from torchrl_pp.config.profile import (
    LEGACY_FLAGS,
    PROFILE_DIR,
    Profile,
    from_tree,
    legacy_flag_error,
    load_profile,
    model_profile,
    profile_fields_help,
    profile_names,
    profile_summaries,
    recipe_profile,
)
from torchrl_pp.config.recipe import (
    CheckpointConfig,
    CollectConfig,
    CurriculumStage,
    EnvConfig,
    EvalConfig,
    ExplorationConfig,
    LoggerConfig,
    PolicyConfig,
    RecipeConfig,
    RunConfig,
    TrainConfig,
    config_from_dict,
    help_lines,
    load_recipe,
    parse_overrides,
    recipe_names,
    recipe_summaries,
)

__all__ = [
    "RecipeConfig", "RunConfig", "EnvConfig", "CurriculumStage", "PolicyConfig", "ExplorationConfig",
    "CollectConfig", "TrainConfig", "EvalConfig", "LoggerConfig", "CheckpointConfig", "recipe_names",
    "parse_overrides", "load_recipe", "config_from_dict", "help_lines", "recipe_summaries",
    "Profile", "load_profile", "profile_names", "profile_summaries", "profile_fields_help", "model_profile",
    "recipe_profile", "from_tree", "PROFILE_DIR", "LEGACY_FLAGS", "legacy_flag_error",
]
