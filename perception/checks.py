"""What ``handover doctor`` checks of the perception backends: for each one configured, its package
imports and its weights file exists and loads; a failure says which key (or package) to fix.

Loading is the real loader (the model is built and its weights read: a few seconds for ResNet-101
or FastSAM on a CPU); nothing runs on an image and nothing is downloaded.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from core.errors import InputError
from perception.config import PerceptionConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BackendCheck:
    name: str
    ok: bool
    detail: str


def _run(name: str, fn: Callable[[], str]) -> BackendCheck:
    """One check: ``fn`` returns the detail of a pass or raises with the operator's sentence."""
    try:
        return BackendCheck(name, True, fn())
    except InputError as exc:  # NotAvailableError too: each names the key or package to fix
        return BackendCheck(name, False, str(exc))
    except Exception as exc:  # a loader bug must not hide the other rows
        log.exception("perception check %s failed", name)
        return BackendCheck(name, False, f"{type(exc).__name__}: {exc}")


def _mediapipe() -> str:
    try:
        import mediapipe as mp
    except Exception as exc:
        raise InputError(f"perception.hand.type mediapipe: the mediapipe package cannot be imported ({exc}); "
                         f"re-run make (it installs mediapipe==0.10.14 with --no-deps)") from None
    return f"mediapipe {getattr(mp, '__version__', '?')} (Hands models in the wheel)"


def _fastsam(weights: str, key: str) -> str:
    from perception.objects.fastsam import load_fastsam

    load_fastsam(weights, key)
    return f"FastSAM {weights} loads ({key})"


def _doh100(weights: str, device: str) -> str:
    from perception.objects.doh100 import load_doh100

    net = load_doh100(weights, device)
    return f"100DOH {weights} loads (pooling {net.pooling_mode}; perception.object.weights)"


def _stereoho(weights: str) -> str:
    from perception.stereoho.checkpoint import read_checkpoint

    ckpt = read_checkpoint(weights, kind="model", key="perception.reconstruction.weights")
    return f"StereoHO {weights} ({ckpt.get('kind')} checkpoint; perception.reconstruction.weights)"


def backend_checks(cfg: PerceptionConfig) -> list[BackendCheck]:
    """One row per configured backend that needs a package or weights (blocks while models load)."""
    rows: list[BackendCheck] = []
    if cfg.type == "rgb":  # the hand and object stages run on images only
        rows.append(_run(f"hand {cfg.hand.type}", _mediapipe))
        obj = cfg.object
        if obj.type == "fastsam":
            rows.append(_run("object fastsam", lambda: _fastsam(obj.weights, "perception.object.weights")))
        elif obj.type == "doh100":
            rows.append(_run("object doh100", lambda: _doh100(obj.weights, obj.device)))
            if obj.fastsam_weights:
                rows.append(_run("object doh100 masks (fastsam)",
                                 lambda: _fastsam(obj.fastsam_weights, "perception.object.fastsam_weights")))
        else:
            rows.append(BackendCheck(f"object {obj.type}", True, "GrabCut, no weights"))
    if cfg.reconstruction.type == "stereoho":
        rows.append(_run("reconstruction stereoho", lambda: _stereoho(cfg.reconstruction.weights)))
    return rows
