"""What a run leaves to look at: the learning curves read back from a run's logs (:mod:`.curves`,
``torchrl-pp curves``) and the pictures of heightmaps, heatmaps and planned poses (:mod:`.pictures`).

The names below are re-exported here and imported on first use, so that plotting curves does not import torch.
"""
from importlib import import_module

_EXPORTS = {
    "curves": ("CURVES", "OFFLINE_CURVES", "read_history", "read_offline_history", "plot_curves", "curves_cli"),
    "pictures": ("rotation_averaged_map", "depth_to_rgb", "heatmap_picture", "draw_gripper", "draw_poses",
                 "inference_picture", "save_png"),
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
