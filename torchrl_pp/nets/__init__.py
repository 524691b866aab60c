"""The networks and the model files: the Grasp, Place, Merge and Window Match NNs (:mod:`.networks`), their
TensorDict modules and the training graph that chains them for the loss (:mod:`.modules`), eval-time BatchNorm
folding (:mod:`.folding`), the weight average a run may serve (:mod:`.weight_average`), saving and loading model
files and run checkpoints (:mod:`.model_io`), and the manifest of the shipped models (:mod:`.model_manifest`).

The names below are re-exported here and imported on first use, so that reading the manifest
(``torchrl-pp models``) does not import torch.
"""
from importlib import import_module

_EXPORTS = {
    "networks": ("NetConfig", "ConvBlock", "FCNN", "GraspNet", "PlaceNet", "MergeNet", "WindowMatchNet",
                 "MERGE_INPUTS", "merge_features", "PickPlaceNets"),
    "modules": ("make_grasp_module", "make_place_module", "make_merge_module", "make_match_module",
                "make_training_graph"),
    "folding": ("fold_batchnorm",),
    "weight_average": ("WeightAverage", "make_weight_average", "served"),
    "model_io": ("MODEL_FILE", "LoadedModel", "save_model", "resolve_model_path", "load_model",
                 "load_training_checkpoint"),
    "model_manifest": ("manifest_path", "load_manifest", "shipped_paths", "file_sha256", "check_files", "models_cli",
                       "MANIFEST_FIELDS"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = list(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"{__name__}.{_MODULE_OF[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *__all__})
