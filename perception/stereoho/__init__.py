"""StereoHO: stereo RGB hand-object reconstruction (the model, inference, training, datasets, metrics).

Public API:
    StereoHO, ModelConfig           the model and its architecture (stored in every checkpoint)
    PatchVQVAE, VQVAESpec           one part's patch-wise VQ-VAE
    fuse_log_probs                  the view fusion (P proportional to the product of the views')
    Predictor, load_model, prepare_view   inference helpers
    save_checkpoint, read_checkpoint, CheckpointError, FORMAT_VERSION
    chamfer_cm2                     the paper's Chamfer distance in cm^2
The ``stereoho`` reconstruction backend is ``perception.reconstruction.stereoho.StereoHOReconstructor``.
CLI: ``python -m handover.stereoho train-vqvae | train-encoder | eval`` (``handover.stereoho``).
"""

from perception.stereoho.checkpoint import FORMAT_VERSION, CheckpointError, read_checkpoint, save_checkpoint
from perception.stereoho.inference import Predictor, load_model, prepare_view
from perception.stereoho.metrics import chamfer_cm2
from perception.stereoho.model import ModelConfig, StereoHO, fuse_log_probs
from perception.stereoho.vqvae import PatchVQVAE, VQVAESpec


__all__ = [
    "FORMAT_VERSION", "CheckpointError", "ModelConfig", "PatchVQVAE", "Predictor", "StereoHO",
    "VQVAESpec", "chamfer_cm2", "fuse_log_probs", "load_model", "prepare_view",
    "read_checkpoint", "save_checkpoint",
]
