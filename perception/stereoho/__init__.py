"""StereoHO: stereo RGB hand-object reconstruction (the model, inference, training, datasets, metrics).

Public API:
    StereoHOReconstructor           the ``stereoho`` backend (perception.reconstruction.type: stereoho)
    StereoHO, ModelConfig           the model and its architecture (stored in every checkpoint)
    PatchVQVAE, VQVAESpec           one part's patch-wise VQ-VAE
    fuse_log_probs                  the view fusion (P proportional to the product of the views')
    Predictor, load_model, prepare_view   inference helpers
    save_checkpoint, read_checkpoint, CheckpointError, FORMAT_VERSION
    chamfer_cm2                     the paper's Chamfer distance in cm^2
CLI: ``python -m perception.stereoho train-vqvae | train-encoder | eval`` (``perception.stereoho.cli``).
"""

from perception.stereoho.checkpoint import FORMAT_VERSION, CheckpointError, read_checkpoint, save_checkpoint
from perception.stereoho.inference import Predictor, load_model, prepare_view
from perception.stereoho.metrics import chamfer_cm2
from perception.stereoho.model import ModelConfig, StereoHO, fuse_log_probs
from perception.stereoho.vqvae import PatchVQVAE, VQVAESpec


def __getattr__(name: str):
    if name == "StereoHOReconstructor":  # lazy: the backend pulls in the reconstruction package
        from perception.stereoho.backend import StereoHOReconstructor

        return StereoHOReconstructor
    raise AttributeError(name)


__all__ = [
    "FORMAT_VERSION", "CheckpointError", "ModelConfig", "PatchVQVAE", "Predictor", "StereoHO",
    "StereoHOReconstructor", "VQVAESpec", "chamfer_cm2", "fuse_log_probs", "load_model", "prepare_view",
    "read_checkpoint", "save_checkpoint",
]
