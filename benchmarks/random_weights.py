"""Random weights in the released checkpoints' layouts, for the detector tests and benchmarks.

The 100DOH layout is built independently of the backend (``perception.objects.doh100``): torchvision's
ResNet-101 names the backbone (conv1/bn1/layer1..3 are the reference's ``RCNN_base.0/1/4/5/6``,
layer4 its ``RCNN_top.0``) and the heads follow ddshan/hand_object_detector's lib/model (RPN with 12
anchors, 3 classes, the extension_layer's contact/offset/side heads). FastSAM is a randomly
initialised YOLOv8-seg with one class that ultralytics builds from its own model definition. The
time of a forward pass does not depend on the weights' values. Shared by tests/ and benchmarks/ (a
benchmark must not import tests); library code never imports this.
"""

from __future__ import annotations

from pathlib import Path

import torch


HEADS = {  # the reference's head layers and their weight shapes (biases: the first dimension)
    "RCNN_rpn.RPN_Conv": (512, 1024, 3, 3),
    "RCNN_rpn.RPN_cls_score": (24, 512, 1, 1),  # 12 anchors x (bg, fg)
    "RCNN_rpn.RPN_bbox_pred": (48, 512, 1, 1),
    "RCNN_cls_score": (3, 2048),  # background, targetobject, hand
    "RCNN_bbox_pred": (12, 2048),  # per-class deltas
    "extension_layer.hand_contact_state_layer.0": (32, 2048),
    "extension_layer.hand_contact_state_layer.3": (5, 32),
    "extension_layer.hand_dydx_layer": (3, 2048),
    "extension_layer.hand_lr_layer": (1, 2048),
}


def authors_state_dict(seed: int = 0, portable_bias: float = 0.0) -> dict[str, torch.Tensor]:
    """A random state dict with the released 100DOH checkpoint's names and shapes."""
    from torchvision.models import resnet101

    torch.manual_seed(seed)
    prefix = {"conv1": "RCNN_base.0", "bn1": "RCNN_base.1", "layer1": "RCNN_base.4", "layer2": "RCNN_base.5",
              "layer3": "RCNN_base.6", "layer4": "RCNN_top.0"}
    out = {}
    for k, v in resnet101(weights=None).state_dict().items():
        head, rest = k.split(".", 1)
        if head != "fc":
            out[f"{prefix[head]}.{rest}"] = v.clone()
    for name, shape in HEADS.items():
        out[name + ".weight"] = torch.randn(shape) * 0.01
        out[name + ".bias"] = torch.zeros(shape[0])
    out["extension_layer.hand_contact_state_layer.3.bias"][3] = portable_bias  # 3: "portable object"
    return out


def save_checkpoint(path: str | Path, state: dict[str, torch.Tensor], pooling_mode: str = "align") -> None:
    """Save ``state`` as the authors' trainval_net.py saves a 100DOH checkpoint."""
    torch.save({"session": 1, "epoch": 8, "model": state, "pooling_mode": pooling_mode, "class_agnostic": False,
                "optimizer": {"state": {}, "param_groups": [{"lr": 0.001, "momentum": 0.9, "params": [0, 1]}]}}, path)


def save_random_model(ultralytics: object, path: Path, task: str = "segment", seed: int = 0, scale: str = "n") -> None:
    """A randomly initialised YOLOv8 (FastSAM-s is the "s" scale of -seg, FastSAM-x the "x") saved by
    ultralytics' own ``Model.save``."""
    import yaml

    name = {"segment": "yolov8-seg.yaml", "detect": "yolov8.yaml"}[task]
    cfg = yaml.safe_load((Path(ultralytics.__file__).parent / "cfg" / "models" / "v8" / name).read_text())
    cfg["nc"] = 1  # FastSAM has one class: "object"
    spec = path.parent / name.replace("yolov8", f"yolov8{scale}")  # ultralytics reads the scale from the name
    spec.write_text(yaml.safe_dump(cfg))
    torch.manual_seed(seed)
    ultralytics.YOLO(str(spec), task=task).save(str(path))
