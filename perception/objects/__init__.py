"""The object held by the hand: box and mask per view (cue-based candidates, GrabCut, FastSAM, 100DOH + a mask in its box)."""

from __future__ import annotations

from perception.config import ObjectConfig
from perception.objects.base import ObjectDetection, ObjectSegmenter


def make_object_segmenter(cfg: ObjectConfig) -> ObjectSegmenter:
    """The configured object backend. Heavy backends are imported only when chosen."""
    if cfg.type == "cues":
        from perception.objects.cues import CueObjects

        return CueObjects(cfg)
    if cfg.type == "grabcut":
        from perception.objects.grabcut import GrabCutObjects

        return GrabCutObjects(cfg)
    if cfg.type == "fastsam":
        from perception.objects.fastsam import FastSAMObjects

        return FastSAMObjects(cfg)
    from perception.objects.doh100 import Doh100Objects

    return Doh100Objects(cfg)


__all__ = ["ObjectDetection", "ObjectSegmenter", "make_object_segmenter"]
