"""The paper's networks (Table I): SCAlexNet ... TMCAlexPWMNet in PyTorch, training and inference.

    model = learned.build_model("tmcalexpwmnet", config="paper")   # or "small" for the CPU
    forces = model(rgb, depth, mask, pwm)   # (B,T,3,H,W), (B,T,1,H,W), (B,T,1,H,W), (B,T,4) -> (B,T,3) N
    path = learned.train_model("mcalexnet", dataset, config="small", epochs=5, out_dir="runs/m")
    forces = learned.load_predictor(path).predict_sequence(seq)      # (T, 3) N
"""
from .alexnet import AlexNetEncoder
from .checkpoint import CheckpointError, load_checkpoint
from .config import CONFIGS, NetConfig, get_config
from rigdata.metrics import force_metrics
from .model import (HYBRID_SPECS, MODEL_NAMES, N_PHYSICS, TABLE_I, ForceNet, ModelSpec, TableIModel, build_model,
                    build_pwm_net, pack_physics)
from .predict import Predictor, load_predictor
from .training import train_model
from .hybrid import train_hybrid

__all__ = ["AlexNetEncoder", "CONFIGS", "NetConfig", "get_config", "MODEL_NAMES", "TABLE_I", "TableIModel", "ForceNet",
           "ModelSpec", "build_model", "build_pwm_net", "train_model", "load_predictor",
           "Predictor", "load_checkpoint", "CheckpointError", "force_metrics", "HYBRID_SPECS", "N_PHYSICS",
           "pack_physics", "train_hybrid"]
