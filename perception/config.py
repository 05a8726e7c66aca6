"""Config sections of the cameras and the perception chain (detection, reconstruction, grasps)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from core.configbase import Section, backends


class CameraConfig(Section):
    """One view (``cameras.views[]``) of every camera backend but realsense (``RealSenseViewConfig``)."""

    name: str = Field(min_length=1)
    width: int = Field(default=640, ge=64, le=3840)
    height: int = Field(default=480, ge=48, le=2160)
    fps: float = Field(default=30.0, gt=0, le=120)
    # YAML file with K (3x3), dist, width, height and T_base_cam (4x4); empty: built-in (sim/scripted).
    calibration: str = ""
    # Hand search region [x0, y0, x1, y1] in pixels (where people hand over); empty: the whole frame.
    roi: list[float] = Field(default_factory=list)
    # Background plate: an image of the empty cell from this camera (`handover record --background`);
    # empty: <recording>/background/<name>.png when a recording has one, else no plate.
    background: str = ""

    @model_validator(mode="after")
    def _roi(self) -> "CameraConfig":
        r = self.roi
        if r and (len(r) != 4 or not (0 <= r[0] < r[2] <= self.width and 0 <= r[1] < r[3] <= self.height)):
            raise ValueError(f"camera {self.name}: roi must be [x0, y0, x1, y1] inside {self.width}x{self.height}, got {r}")
        return self


class RealSenseViewConfig(CameraConfig):
    """A live D435i view: its serial and whether it also streams depth."""

    # RealSense serial number (`rs-enumerate-devices -s`).
    serial: str = Field(min_length=1)
    depth: bool = False  # also stream aligned depth (for the depth baseline)


def _default_views() -> list[CameraConfig]:
    return [CameraConfig(name="left"), CameraConfig(name="right")]


def _require_unique(values: list[str], what: str) -> None:
    """Raise ``ValueError`` naming ``what`` when ``values`` repeat one."""
    if len(set(values)) != len(values):
        raise ValueError(f"{what} must be unique, got {values}")


class _CamerasCommon(Section):
    """The keys of every camera backend."""

    views: list[CameraConfig] = Field(default_factory=_default_views, min_length=1, max_length=8)
    # Frames of the views whose capture times differ by more than this are not paired.
    sync_tolerance_s: float = Field(default=0.02, gt=0, le=1.0)
    # A camera that delivers no frame for this long is a hardware fault.
    frame_timeout_s: float = Field(default=2.0, gt=0, le=30)
    # `handover record`: mp4 (H.264, one file per camera) or png / jpg (a folder of images per camera).
    record_format: Literal["mp4", "png", "jpg"] = "mp4"

    @model_validator(mode="after")
    def _unique(self) -> "_CamerasCommon":
        _require_unique([v.name for v in self.views], "camera names")
        return self


class ScriptedCamerasConfig(_CamerasCommon):
    """``cameras.type: scripted``: blank frames of the scripted person's cell."""

    type: Literal["scripted"] = "scripted"


class SimCamerasConfig(_CamerasCommon):
    """``cameras.type: sim``: the MuJoCo cell's rendered camera rig (its settings are in ``sim``)."""

    type: Literal["sim"] = "sim"


class RealSenseCamerasConfig(_CamerasCommon):
    """``cameras.type: realsense``: live D435i cameras by serial."""

    type: Literal["realsense"] = "realsense"
    views: list[RealSenseViewConfig] = Field(min_length=1, max_length=8)  # type: ignore[assignment]
    # A RealSense that drops off USB is reconnected: this many attempts, this far apart, then a fault.
    reconnect_attempts: int = Field(default=5, ge=0, le=100)
    reconnect_wait_s: float = Field(default=1.0, gt=0, le=30)

    @model_validator(mode="after")
    def _serials(self) -> "RealSenseCamerasConfig":
        _require_unique([v.serial for v in self.views], "camera serials")
        return self


class RecordingCamerasConfig(_CamerasCommon):
    """``cameras.type: recording``: a recording folder (or RealSense file) played back."""

    type: Literal["recording"] = "recording"
    # The recording folder (with recording.yaml; see perception/cameras/recording.py).
    recording: str = ""
    # 1 plays at the recorded rate (paced to the stamps), 2 twice as fast, 0 as fast as read.
    playback_speed: float = Field(default=1.0, ge=0, le=100)
    # A frame that cannot be decoded (or has the wrong size) is skipped with a warning naming its
    # file; with strict_recording (`handover run --dry-run --strict`) it ends the run (exit 2).
    strict_recording: bool = False


# The ``cameras`` section: one class per backend, chosen by ``type``.
CamerasConfig = backends(ScriptedCamerasConfig, SimCamerasConfig, RealSenseCamerasConfig, RecordingCamerasConfig)


class TriangulationConfig(Section):
    # The paper's check: the object centroid reprojects within 5 px in each view.
    max_reprojection_px: float = Field(default=5.0, gt=0, le=100)


class HandConfig(Section):
    # mediapipe: MediaPipe Hands (models in the wheel). The paper's FrankMocap is not offered (README).
    type: Literal["mediapipe"] = "mediapipe"
    model_complexity: int = Field(default=0, ge=0, le=1)  # MediaPipe: 0 lite (fast), 1 full
    min_detection_confidence: float = Field(default=0.5, gt=0, lt=1)
    min_tracking_confidence: float = Field(default=0.5, gt=0, lt=1)
    max_hands: int = Field(default=1, ge=1, le=4)
    prefer: Literal["any", "left", "right"] = "any"  # which hand, when several are seen
    mirrored_input: bool = False  # True only for selfie-style (horizontally flipped) images
    # Small hands (~60 px at 1-2 m in 1280x720): tracked by the landmark model on the region from the
    # last landmarks (presence >= min_tracking_confidence); a hand the landmark model drops is looked
    # for by the palm detector in a crop of crop_scale x its size (at least min_crop_px), which a lost
    # hand keeps for track_frames frames.
    # The tracked region's side in the landmarks' extent (MediaPipe's hand tracking: 2.0). 2.3 on the
    # composite footage: a quarter of the drops, more valid pairs, higher IoU; 2.6 lost the hand's
    # landmarks (README: RGB perception latency).
    track_region_scale: float = Field(default=2.3, ge=1.5, le=3.0)
    crop_scale: float = Field(default=3.0, ge=1.5, le=10)
    min_crop_px: int = Field(default=192, ge=64, le=2160)
    track_frames: int = Field(default=5, ge=0, le=300)
    full_frame: bool = True  # search the full frame (or the view's roi) when nothing is tracked
    # ... and this many tiles of tile_px squares per frame, round robin (0: no tiles).
    tiles_per_frame: int = Field(default=1, ge=0, le=32)
    tile_px: int = Field(default=400, ge=96, le=2160)
    # A hand one view sees and another does not is searched in the other along its epipolar line
    # (depths epipolar_depth_m from the seeing camera), in this many crops per frame, round robin.
    epipolar_crops_per_frame: int = Field(default=3, ge=0, le=32)
    epipolar_depth_m: list[float] = Field(default_factory=lambda: [0.3, 3.0], min_length=2, max_length=2)
    # While a lost hand's crop is kept (track_frames), the wide search (full frame or roi, tiles,
    # epipolar crops) runs every this many frames; the crop itself is tried every frame. 2 halves a
    # lost frame's cost but finds a hand that jumped later (README: RGB perception latency).
    search_every_frames: int = Field(default=1, ge=1, le=30)
    # Each view's hand (MediaPipe, silhouette, PnP), person map and object candidates on its own
    # thread, the views at once (MediaPipe releases the GIL while its graphs run): wall p50 41-42
    # against 53-66 ms one after the other on the 2-core machine, for 2-3 ms more CPU (README: RGB
    # perception latency).
    parallel_views: bool = True

    @model_validator(mode="after")
    def _depths(self) -> "HandConfig":
        near, far = self.epipolar_depth_m
        if not 0.05 <= near < far <= 20.0:
            raise ValueError(f"epipolar_depth_m must be [near, far] with 0.05 <= near < far <= 20 m, "
                             f"got {list(self.epipolar_depth_m)}")
        return self
    # Silhouette widths as fractions of the palm length (wrist to middle knuckle) in the image.
    finger_width_ratio: float = Field(default=0.22, gt=0, le=1)
    thumb_width_ratio: float = Field(default=0.26, gt=0, le=1)
    palm_margin_ratio: float = Field(default=0.05, ge=0, le=0.5)
    # Landmarks reprojecting worse than this are left out of the two-view wrist refinement.
    max_landmark_reprojection_px: float = Field(default=12.0, gt=0, le=200)
    # A view whose own (PnP) wrist lies farther than this from the triangulated one is reported in
    # observations.jsonl (wrist_disagreement) and not used.
    max_wrist_disagreement_m: float = Field(default=0.10, gt=0, le=5.0)


class _ObjectMask(Section):
    """The keys of every object backend: where the object is searched and which masks are kept."""

    # The object is searched in the hand's box grown by this factor (it is held, so it is near).
    search_scale: float = Field(default=2.2, ge=1.0, le=6)
    # An object mask smaller / larger than these multiples of the hand's area is rejected.
    min_area_ratio: float = Field(default=0.03, gt=0, le=10)
    max_area_ratio: float = Field(default=8.0, gt=0, le=100)


class _GrabCut(Section):
    grabcut_iterations: int = Field(default=2, ge=1, le=10)
    work_px: int = Field(default=96, ge=32, le=1024)  # GrabCut runs at most this big (then upsampled)


class _Weights(Section):
    weights: str = ""  # the backend's checkpoint path
    device: Literal["cpu", "cuda"] = "cpu"


class _FastSAM(Section):
    fastsam_imgsz: int = Field(default=640, ge=128, le=2048)
    fastsam_conf: float = Field(default=0.4, gt=0, lt=1)
    fastsam_iou: float = Field(default=0.9, gt=0, lt=1)


class CuesObjectConfig(_GrabCut, _ObjectMask):
    """``object.type: cues``: no weights; candidates all round the hand chosen by the cell's cues
    (perception/objects/cues.py). Each cue can be switched off (the README's ablation measures
    them): candidates in a ring all round the hand (off: a disc beyond the fingertips), the person
    (selfie segmentation), the background plate, the robot (its gripper projected from the measured
    pose, live cameras only), the stereo choice of the pair, the mask tracked from frame to frame."""

    type: Literal["cues"] = "cues"
    cue_ring: bool = True
    cue_grabcut: bool = False  # GrabCut refines the seeds (measured worse on the composite footage: README)
    cue_skin: bool = True  # the hand as the skin-coloured pixels round the silhouette (its own chroma)
    cue_person: bool = True
    cue_background: bool = True
    cue_robot: bool = True
    cue_stereo: bool = True
    cue_tracking: bool = True
    person_every_frames: int = Field(default=2, ge=1, le=30)  # selfie segmentation per view every n frames
    person_min_prob: float = Field(default=0.15, ge=0, lt=1)  # below: the room, never the object
    # 8-bit difference from the plate that is a change (22 missed a glass in front of the white wall; README)
    background_diff: float = Field(default=12.0, gt=0, le=255)
    track_frames: int = Field(default=10, ge=0, le=300)  # a lost object's position is kept this many frames
    max_candidates: int = Field(default=4, ge=1, le=16)  # per view
    # A held container's equivalent diameter (m); candidates outside are penalised in the stereo choice.
    object_size_m: list[float] = Field(default_factory=lambda: [0.025, 0.22], min_length=2, max_length=2)

    @model_validator(mode="after")
    def _sizes(self) -> "CuesObjectConfig":
        lo, hi = self.object_size_m
        if not 0 < lo < hi <= 2.0:
            raise ValueError(f"object_size_m must be [min, max] with 0 < min < max <= 2 m, got {list(self.object_size_m)}")
        return self


class GrabCutObjectConfig(_GrabCut, _ObjectMask):
    """``object.type: grabcut``: no weights; GrabCut seeded beyond the fingertips."""

    type: Literal["grabcut"] = "grabcut"


class FastSAMObjectConfig(_FastSAM, _Weights, _ObjectMask):
    """``object.type: fastsam``: FastSAM through ultralytics with a weights file."""

    type: Literal["fastsam"] = "fastsam"


class Doh100ObjectConfig(_FastSAM, _GrabCut, _Weights, _ObjectMask):
    """``object.type: doh100``: the 100DOH hand-object detector (its checkpoint
    faster_rcnn_1_8_132028.pth in ``weights``) gives the held object's box, segmented inside - by
    FastSAM with ``fastsam_weights`` (the paper's pipeline), else by GrabCut from the box."""

    type: Literal["doh100"] = "doh100"
    fastsam_weights: str = ""
    # The image is scaled so its short side is this (long side at most max), as trained.
    doh100_short_side_px: int = Field(default=600, ge=64, le=2160)
    doh100_max_side_px: int = Field(default=1000, ge=64, le=4096)
    doh100_hand_thresh: float = Field(default=0.5, gt=0, lt=1)  # the authors' demo thresholds
    doh100_object_thresh: float = Field(default=0.5, gt=0, lt=1)
    doh100_nms_iou: float = Field(default=0.3, gt=0, lt=1)
    doh100_proposals: int = Field(default=300, ge=1, le=2000)  # RPN proposals scored per image (the reference: 300)
    # The 100DOH hand must overlap the MediaPipe hand's box at least this much (IoU) to be it.
    doh100_min_hand_iou: float = Field(default=0.2, ge=0, le=1)


# The ``perception.object`` section: one class per backend, chosen by ``type``.
ObjectConfig = backends(CuesObjectConfig, GrabCutObjectConfig, FastSAMObjectConfig, Doh100ObjectConfig)


class StereoHOConfig(Section):
    """StereoHO model sizes and inference settings (perception.reconstruction.stereoho).

    The architecture keys (grid .. head_attention) must match the checkpoint's own model config;
    the backend says which differ. Defaults are the authors' code: a 128^3 T-SDF over cube_m,
    16^3-voxel patches (8^3 latent cells), codebook 256 x 128 (the paper: 512 x 128).
    """

    grid: int = Field(default=128, ge=8, le=512)  # T-SDF resolution per side (voxels)
    patch: int = Field(default=16, ge=2, le=64)  # voxels per patch side (latent = grid / patch)
    truncation_m: float = Field(default=0.02, gt=0, le=0.2)  # T-SDF truncation (+-, m)
    codebook_size: int = Field(default=256, ge=2, le=8192)  # C
    embed_dim: int = Field(default=128, ge=2, le=1024)  # S
    vqvae_channels: int = Field(default=64, ge=4, le=512)  # widest 3D conv of the patch encoder / decoder
    backbone_width: int = Field(default=64, ge=8, le=128)  # ResNet-18 base width (64: standard, ImageNet-loadable)
    crop_px: int = Field(default=256, ge=32, le=1024)  # square 4-channel crops (masked RGB + object mask)
    crop_pad: float = Field(default=1.3, ge=1.0, le=4.0)  # crop side = pad x the hand+object box's longer side
    head_channels: int = Field(default=128, ge=8, le=1024)  # width of the 3D prediction heads
    head_blocks: int = Field(default=2, ge=0, le=16)  # 3D residual blocks per head
    head_attention: bool = True  # one self-attention block over the latent cells per head
    # Inference: the T-SDF is sampled on query_grid^3 points over the cube; |s| < surface_m is surface.
    query_grid: int = Field(default=40, ge=4, le=512)
    surface_m: float = Field(default=0.01, gt=0, le=0.1)
    dtype: Literal["float32", "bfloat16", "float16"] = "float32"  # autocast dtype on CUDA (CPU: float32)
    max_points: int = Field(default=0, ge=0, le=10_000_000)  # per part after the threshold; 0: all

    @model_validator(mode="after")
    def _patches(self) -> "StereoHOConfig":
        if self.grid % self.patch:
            raise ValueError(f"grid ({self.grid}) must be a multiple of patch ({self.patch})")
        if self.patch & (self.patch - 1):
            raise ValueError(f"patch ({self.patch}) must be a power of two")
        if self.surface_m > self.truncation_m:
            raise ValueError(f"surface_m ({self.surface_m}) must be at most truncation_m ({self.truncation_m})")
        return self


class _ReconstructionCommon(Section):
    """The keys of every reconstruction backend: the grid, keep-best tracking, the empty result."""

    cube_m: float = Field(default=0.52, gt=0.05, le=2.0)  # grid side, centred on the wrist
    voxel_m: float = Field(default=0.01, gt=0.001, le=0.1)
    # Keep-best tracking: keep a new reconstruction when its quality (sum of IoUs) beats the kept
    # one or reaches this threshold (the reference: 4 IoUs, >= 2.1).
    keep_quality: float = Field(default=2.1, ge=0)
    reset_after_failures: int = Field(default=10, ge=1, le=1000)
    # A reconstruction with fewer hand or object points than this (after outlier removal) is empty.
    min_points: int = Field(default=10, ge=4, le=100000)
    # True: reconstruct on a thread of its own (perception/reconstruction/background.py). A valid
    # frame is handed over whenever that thread is idle and the others skip the reconstruction,
    # but every frame still re-anchors the kept grasps on its own wrist pose, so targets keep the
    # camera's rate and age whatever one reconstruction costs. For a backend slower than the frame
    # interval on the machine it runs on (StereoHO on a CPU; the visual hull on a loaded 2-core
    # machine, where in line the targets were 0.23-0.31 s old at p50 against 0.16 s with it, and
    # task.target_max_age_s is 0.3 s). False reconstructs every valid frame in line.
    background: bool = True

    @model_validator(mode="after")
    def _sizes(self) -> "_ReconstructionCommon":
        if self.voxel_m * 4 > self.cube_m:
            raise ValueError(f"voxel_m ({self.voxel_m}) must be at most cube_m / 4 ({self.cube_m / 4})")
        return self


class _DepthRange(Section):
    # Readings outside this range are sensor noise (D435i: ~0.1 m min range).
    depth_min_m: float = Field(default=0.1, ge=0.0, le=2.0)
    depth_max_m: float = Field(default=3.0, gt=0.1, le=20.0)

    @model_validator(mode="after")
    def _range(self) -> "_DepthRange":
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError(f"depth_max_m ({self.depth_max_m}) must exceed depth_min_m ({self.depth_min_m})")
        return self


class VisualHullConfig(_DepthRange, _ReconstructionCommon):
    """``reconstruction.type: visual_hull``: voxel carving from the masks (and aligned depth)."""

    type: Literal["visual_hull"] = "visual_hull"
    # The hand occludes the object in some view (and the object the hand), which leaves holes in
    # each mask. True: an object (hand) voxel needs the hand-or-object mask in every view and the
    # object (hand) mask in at least one (occlusion-aware carving); False: its own mask in every
    # view (plain carving, which cuts away the object behind the fingers and the fingers behind
    # the object).
    occlusion_aware: bool = True
    # With aligned depth: carve the free space in front of every reading that hits the hand or
    # object (pixel in a mask, back-projection inside the cube) from both volumes. Two silhouettes
    # alone leave a box ~3x too wide; no effect on views without depth.
    depth_carving: bool = True
    # A voxel is free only when its centre's camera z is this far in front of the reading: room
    # for depth noise and for the reading being of the pixel's ray, not the centre's. Seen faces
    # keep a shell of ~margin x cos(incidence): in the MuJoCo cell (exact depth, 1 cm voxels) the
    # 7 cm tea box is graspable (< 7.5 cm) up to ~0.012; at 0.015 it is 9-10 cm wide. Raise it if
    # a real sensor's noise punches holes in the hull.
    depth_carve_margin_m: float = Field(default=0.011, gt=0.0, le=0.2)


class DepthReconstructionConfig(_DepthRange, _ReconstructionCommon):
    """``reconstruction.type: depth``: the depth baseline (aligned depth back-projected in the masks)."""

    type: Literal["depth"] = "depth"


class StereoHOReconstructionConfig(_ReconstructionCommon):
    """``reconstruction.type: stereoho``: the StereoHO network from a checkpoint (empty ``weights``:
    the shipped one)."""

    type: Literal["stereoho"] = "stereoho"
    weights: str = ""  # StereoHO checkpoint path
    device: Literal["cpu", "cuda"] = "cpu"
    # Model sizes and inference settings.
    stereoho: StereoHOConfig = StereoHOConfig()


# The ``perception.reconstruction`` section: one class per backend, chosen by ``type``.
ReconstructionConfig = backends(VisualHullConfig, DepthReconstructionConfig, StereoHOReconstructionConfig)


class GraspConfig(Section):
    num_candidates: int = Field(default=200, ge=1, le=5000)
    max_width_m: float = Field(default=0.085, gt=0, le=0.3)  # Robotiq 2F-85 stroke
    # The opening must exceed the object's width along the closing axis by at least this (in total).
    width_margin_m: float = Field(default=0.01, ge=0, le=0.05)
    friction_coeff: float = Field(default=0.5, gt=0, le=2.0)
    # Grasp frame: the origin is the point between the fingertips (the control TCP), the fingers
    # reach finger_depth_m back from it to the palm, the contacts lie grasp_depth_m behind the tips.
    finger_depth_m: float = Field(default=0.04, gt=0, le=0.2)
    grasp_depth_m: float = Field(default=0.01, ge=0, le=0.1)
    finger_width_m: float = Field(default=0.022, gt=0, le=0.1)  # 2F-85 pad width (along y)
    palm_width_m: float = Field(default=0.04, gt=0, le=0.2)  # gripper body thickness (along y)
    # Hand-clearance box in the grasp frame: what the open gripper sweeps on its way in. The
    # reference used x +-0.035, y +-0.01, z -0.15..0.20 in GraspNet's frame (origin at the gripper
    # base); here the origin is between the fingertips, so: across the open fingers and their pads
    # (85 mm + 2 x 12 mm) and 10 mm beyond (+-0.065: at +-0.055 the finger link of the sim's gripper,
    # 58.5 mm out, passed 5 mm from the red cup's holding fingers), the 22 mm pad width and 10 mm
    # either side (+-0.021: at +-0.015 the red cup's pads came 4-5 mm from them), from 0.15 m behind the tips
    # (fingers, body, wrist) to 0.02 m ahead of them. Nothing of the gripper goes farther ahead;
    # the reference's 0.20 m there reached through the object into the holding hand and rejected
    # every grasp of an object held from behind.
    clearance_half_x_m: float = Field(default=0.065, gt=0, le=0.3)
    clearance_half_y_m: float = Field(default=0.021, gt=0, le=0.3)
    clearance_z_min_m: float = Field(default=-0.15, ge=-1.0, le=0)
    clearance_z_max_m: float = Field(default=0.02, ge=0, le=1.0)
    # No hand points means the clearance cannot be checked: plan nothing rather than risk the hand.
    require_hand_points: bool = True
    # Sampling: num_candidates * sample_factor raw grasps, approach_samples approach directions
    # (evenly around the closing axis) per contact pair; the best num_candidates are kept.
    sample_factor: int = Field(default=4, ge=1, le=50)
    approach_samples: int = Field(default=8, ge=1, le=64)
    normal_neighbours: int = Field(default=12, ge=4, le=64)  # k of the PCA normal estimate
    # A second contact lies within this of the closing line (at least the cloud's point spacing).
    contact_radius_m: float = Field(default=0.005, gt=0, le=0.05)
    min_object_points: int = Field(default=10, ge=4, le=100000)
    seed: int = Field(default=0, ge=0)  # sampling is deterministic per cloud, for repeatable plans
    # Score = weighted mean of antipodality, width margin, centring and approach alignment (0..1).
    weight_antipodal: float = Field(default=0.4, ge=0, le=1.0)
    weight_width: float = Field(default=0.2, ge=0, le=1.0)
    weight_centre: float = Field(default=0.2, ge=0, le=1.0)
    weight_approach: float = Field(default=0.2, ge=0, le=1.0)
    # With an approach hint, grasps whose approach deviates more than this from it are dropped
    # (0.8 rad, 45 deg: the gripper comes from the robot's side, where two side cameras see the
    # object's width best; sideways approaches close along the visual hull's long, bloated axis).
    approach_max_angle_rad: float = Field(default=0.8, gt=0, le=3.1416)
    # Selection: cost = position distance + rotation_weight * angle; switch only if better by this.
    rotation_weight_m_per_rad: float = Field(default=0.05, ge=0, le=1.0)
    hysteresis_m: float = Field(default=0.02, ge=0, le=0.5)
    # ... less hand_distance_weight x the distance from the grasp's clearance box (above) to the
    # nearest hand point, up to hand_distance_cap_m: the arm's speed cap falls toward the hand
    # (safety.hand_slow_zone_m), so a grasp 1 cm farther from the fingers is both clearer of them
    # and reached sooner in the last, slowest centimetres. 0: the nearest clear grasp. The cap
    # keeps the preference from steering to the ends of the object: with 0.12 m it chose grasps
    # tilted across an 80 mm cup (86 mm between the pads), and one fell over at the release.
    hand_distance_weight: float = Field(default=2.0, ge=0, le=10.0)
    hand_distance_cap_m: float = Field(default=0.05, ge=0, le=0.5)
    # ... plus score_weight_m x how far the grasp's planner score (0..1) falls short of the best
    # one's. Without it the room from the hand alone chose, for the make demo's red cup, a grasp
    # scored 0.25 over one scored 0.59 that had 39 mm of room already: tilted across the 80 mm
    # cup, 84 mm between the pads, and the cup fell over at the release. 0: scores unused.
    score_weight_m: float = Field(default=0.1, ge=0, le=1.0)
    # The chosen grasp's velocity (HandoverTarget.v_base_mps): a least-squares fit to the wrist
    # poses of this window (s; 0: none). The grasp approach moves the pose seen on by it to now,
    # so the fingers close where a swaying cup is, not where it was a perception latency ago.
    velocity_window_s: float = Field(default=0.25, ge=0, le=2.0)
    # ... clipped to this speed (m/s): faster is a wrong wrist pose, not a person.
    velocity_max_mps: float = Field(default=1.0, gt=0, le=5.0)

    @model_validator(mode="after")
    def _geometry(self) -> "GraspConfig":
        if self.grasp_depth_m >= self.finger_depth_m:
            raise ValueError(f"grasp_depth_m ({self.grasp_depth_m}) must be less than finger_depth_m ({self.finger_depth_m})")
        if self.width_margin_m >= self.max_width_m:
            raise ValueError(f"width_margin_m ({self.width_margin_m}) must be less than max_width_m ({self.max_width_m})")
        if self.weight_antipodal + self.weight_width + self.weight_centre + self.weight_approach <= 0:
            raise ValueError("at least one of the grasp score weights must be positive")
        return self


class PerceptionConfig(Section):
    # scripted: a scripted person (no images are read); sim: simulator ground truth;
    # rgb: MediaPipe hands + object segmentation on real images.
    type: Literal["scripted", "sim", "rgb"] = "scripted"
    triangulation: TriangulationConfig = TriangulationConfig()
    hand: HandConfig = HandConfig()
    object: ObjectConfig = CuesObjectConfig()
    reconstruction: ReconstructionConfig = VisualHullConfig()
    grasps: GraspConfig = GraspConfig()
