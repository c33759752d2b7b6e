"""CroCo-DVO PyTorch reference: CroCo ViT backbone + depth head + pose head (see docs/MODEL.md)."""
from .config import CONFIG_NAMES, VARIANTS, DVOConfig, config_from_dict, config_to_dict, get_config
from .geometry import axis_angle_to_matrix, pose6_to_matrix
from .model import (CroCoDVO, DVOOutput, freeze_backbone_for_adapters, is_backbone_parameter,
                    randomize_for_tests, trainable_parameters)
from .preprocess import images_to_tensor
from .checkpoint import (config_from_croco, load_croco_backbone, load_training_checkpoint,
                         model_from_training_checkpoint, parse_croco_kwargs, save_training_checkpoint)
from .stream import run_stream

__all__ = [
    "CONFIG_NAMES", "VARIANTS", "DVOConfig", "config_from_dict", "config_to_dict", "get_config",
    "axis_angle_to_matrix", "pose6_to_matrix",
    "CroCoDVO", "DVOOutput", "freeze_backbone_for_adapters", "is_backbone_parameter",
    "randomize_for_tests", "trainable_parameters",
    "images_to_tensor",
    "config_from_croco", "load_croco_backbone", "load_training_checkpoint",
    "model_from_training_checkpoint", "parse_croco_kwargs", "save_training_checkpoint",
    "run_stream",
]
