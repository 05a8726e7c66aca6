"""The stereoho backend on a synthetic stereo frame: crops, model, the shared finish(), errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.errors import InputError
from core.types import Reconstruction
from perception.geometry_utils import T_cam_frame, pixel_indices, project_points
from perception.reconstruction import make_reconstructor, postprocess, stereoho as backend_mod
from perception.reconstruction.base import gather_views
from perception.reconstruction.stereoho import StereoHOReconstructor
from perception.stereoho.checkpoint import save_checkpoint
from perception.stereoho.geometry import crop_box, grid_points, make_crop
from perception.stereoho.inference import Predictor
from perception.stereoho.model import StereoHO
from perception.stereoho.synthetic import tsdf_of


@pytest.fixture()
def weights(tmp_path, tiny_cfg):
    torch.manual_seed(0)
    model = StereoHO(tiny_cfg)
    return str(save_checkpoint(tmp_path / "stereoho.pt", kind="model", model_config=tiny_cfg, state_dict=model.state_dict()))


def test_factory_builds_the_backend_and_it_runs_through_finish(weights, tiny_rec_cfg, tiny_cfg, scene,
                                                               monkeypatch) -> None:
    calls = []
    real_finish = postprocess.finish

    def spy(*args, **kwargs):
        calls.append(kwargs["backend"])
        return real_finish(*args, **kwargs)

    monkeypatch.setattr(backend_mod, "finish", spy)
    rec = make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": weights, "min_points": 4}))
    assert isinstance(rec, StereoHOReconstructor)
    # A model that decodes all free space: finish() reports too few points, naming the part.
    free = {p: torch.full((tiny_cfg.grid,) * 3, tiny_cfg.truncation_m) for p in ("hand", "object")}
    monkeypatch.setattr(Predictor, "tsdf", lambda self, views: free)
    result = rec.reconstruct(scene.frame(), scene.observation())
    assert calls == ["stereoho"]
    assert not result.ok and result.reason.startswith("stereoho: 0 hand points after mask outlier removal")
    # The real model's forward pass on a real crop: whatever it predicts went through finish().
    monkeypatch.undo()
    monkeypatch.setattr(backend_mod, "finish", spy)
    raw = rec.predictor.predict([backend_mod.prepare_view(tiny_cfg, scene.images[v], scene.hand_masks[v],
                                                         scene.object_masks[v], scene.calibs[v], scene.T_base_wrist,
                                                         rec.predictor.cells) for v in range(2)])
    result = rec.reconstruct(scene.frame(), scene.observation())
    assert calls == ["stereoho", "stereoho"]
    want = real_finish(gather_views(scene.frame(), scene.observation())[0], scene.T_base_wrist,
                       raw["hand"], raw["object"], t_s=0.0, backend="stereoho", min_points=4)
    assert result.ok == want.ok and result.reason == want.reason
    if result.ok:
        assert np.array_equal(result.reconstruction.object_points_wrist, want.reconstruction.object_points_wrist)


def test_exact_tsdfs_give_a_good_reconstruction(weights, tiny_rec_cfg, tiny_cfg, scene, monkeypatch) -> None:
    """With the model's T-SDF replaced by the exact one, the backend's plumbing must give a near-perfect cloud."""
    exact = {"hand": torch.from_numpy(tsdf_of(scene.hand, tiny_cfg)), "object": torch.from_numpy(tsdf_of(scene.object, tiny_cfg))}
    monkeypatch.setattr(Predictor, "tsdf", lambda self, views: exact)
    rec = make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": weights}))
    result = rec.reconstruct(scene.frame(t_s=1.5), scene.observation(t_s=1.5))
    assert result.ok, result.reason
    r = result.reconstruction
    assert isinstance(r, Reconstruction) and r.backend == "stereoho" and r.t_s == 1.5
    assert set(r.ious) == {"cam0/hand", "cam0/object", "cam1/hand", "cam1/object"}
    assert r.quality / 4 > 0.5, r.ious
    # finish() removed every point outside the masks: all hand points project into the hand or
    # object mask of every view (the object may hide the hand in one) and the hand mask of one.
    seen_as_hand = np.zeros(len(r.hand_points_wrist), bool)
    for calib, hm, om in zip(scene.calibs, scene.hand_masks, scene.object_masks):
        uv, front = project_points(calib, T_cam_frame(calib, scene.T_base_wrist), r.hand_points_wrist)
        idx, inside = pixel_indices(uv, front, calib.width, calib.height)
        assert np.all(inside & (hm | om).ravel()[idx])
        seen_as_hand |= hm.ravel()[idx]
    assert seen_as_hand.all()
    # and the points are on the true surfaces (query grid of 1 cm, |s| < 8 mm).
    assert np.abs(scene.hand.sdf(r.hand_points_wrist)).max() < 0.01
    assert np.abs(scene.object.sdf(r.object_points_wrist)).max() < 0.01


def test_one_view_and_three_views(weights, tiny_rec_cfg, tiny_cfg, monkeypatch) -> None:
    from perception.stereoho.synthetic import make_scene

    sc = make_scene(np.random.default_rng(5), views=3, width=160, height=120)
    rec = make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": weights, "min_points": 4}))
    pred = rec.predictor
    exact = {"hand": torch.from_numpy(tsdf_of(sc.hand, tiny_cfg)), "object": torch.from_numpy(tsdf_of(sc.object, tiny_cfg))}
    seen = []

    def count(self, views):
        seen.append(len(views))
        return exact

    monkeypatch.setattr(Predictor, "tsdf", count)
    three = rec.reconstruct(sc.frame(), sc.observation())
    obs1 = sc.observation()
    obs1 = type(obs1)(frame_index=0, t_s=0.0, views=obs1.views[:1], valid=True, T_base_wrist=sc.T_base_wrist)
    one = rec.reconstruct(sc.frame(), obs1)
    assert seen == [3, 1]
    assert three.ok and one.ok, (three.reason, one.reason)
    assert set(three.reconstruction.ious) == {f"cam{v}/{p}" for v in range(3) for p in ("hand", "object")}
    assert set(one.reconstruction.ious) == {"cam0/hand", "cam0/object"}
    # Fewer views constrain the outlier removal less: one view keeps at least what three keep.
    assert len(one.reconstruction.object_points_wrist) >= len(three.reconstruction.object_points_wrist) > 0
    assert pred.device.type == "cpu"


def test_no_wrist_pose_and_cuda_without_a_gpu(weights, tiny_rec_cfg, scene) -> None:
    rec = make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": weights}))
    obs = scene.observation()
    bare = type(obs)(frame_index=0, t_s=0.0, views=tuple(type(v)(camera=v.camera, hand_mask=v.hand_mask,
                     object_mask=v.object_mask) for v in obs.views))
    result = rec.reconstruct(scene.frame(), bare)
    assert not result.ok and "wrist pose" in result.reason
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match=r"perception\.reconstruction\.device is 'cuda'"):
            make_reconstructor(tiny_rec_cfg.model_copy(update={"weights": weights, "device": "cuda"}))


def test_crop_transform_maps_projected_points_into_the_crop(scene, tiny_cfg) -> None:
    hm, om = scene.hand_masks[0], scene.object_masks[0]
    box = crop_box(hm, om, pad=1.3, out_px=64)
    crop = make_crop(scene.images[0], hm, om, box)
    # Object-mask pixels (source) land on object-mask pixels of the crop's 4th channel.
    vs, us = np.nonzero(om)
    uvh = np.stack([us, vs, np.ones_like(us)], axis=1).astype(float) @ box.A.T
    cu, cv = np.rint(uvh[:, 0]).astype(int), np.rint(uvh[:, 1]).astype(int)
    ok = (cu >= 0) & (cu < 64) & (cv >= 0) & (cv < 64)
    assert ok.all()
    assert crop[3, cv, cu].mean() > 0.8
    # The box is square around both masks, padded.
    ys, xs = np.nonzero(hm | om)
    assert box.side_px == pytest.approx(1.3 * max(xs.ptp() + 1, ys.ptp() + 1))
    assert grid_points(0.32, 4).shape == (64, 3)


def _ship(tmp_path, tiny_cfg, monkeypatch):
    """Tiny stand-ins for the shipped weights and their sizes file."""
    import yaml

    torch.manual_seed(1)
    w = save_checkpoint(tmp_path / "shipped.pt", kind="model", model_config=tiny_cfg, state_dict=StereoHO(tiny_cfg).state_dict())
    sizes = {k: getattr(tiny_cfg, k) for k in ("grid", "patch", "truncation_m", "codebook_size", "embed_dim",
                                               "vqvae_channels", "backbone_width", "crop_px", "crop_pad",
                                               "head_channels", "head_blocks", "head_attention")}
    sizes.update(query_grid=24, surface_m=0.007)
    y = tmp_path / "cell.yaml"
    y.write_text(yaml.safe_dump({"perception": {"reconstruction": {"cube_m": tiny_cfg.cube_m, "stereoho": sizes}}}))
    monkeypatch.setattr(backend_mod, "SHIPPED_WEIGHTS", w)
    monkeypatch.setattr(backend_mod, "SHIPPED_SIZES", y)
    return w


def test_no_weights_key_uses_the_shipped_weights_with_their_sizes(tmp_path, tiny_cfg, scene, monkeypatch) -> None:
    from perception.config import StereoHOReconstructionConfig

    w = _ship(tmp_path, tiny_cfg, monkeypatch)
    rec = make_reconstructor(StereoHOReconstructionConfig())
    assert rec.cfg.weights == str(w) and rec.model_cfg == tiny_cfg
    assert rec.cfg.stereoho.query_grid == 24 and rec.cfg.stereoho.surface_m == 0.007
    assert rec.predictor.query_points.shape == (24**3, 3)
    # A key the config sets explicitly wins where it is an inference setting ...
    rec = make_reconstructor(StereoHOReconstructionConfig(stereoho={"query_grid": 20}))
    assert rec.predictor.query_points.shape == (20**3, 3)
    # ... and is an error naming it where it contradicts the shipped architecture.
    with pytest.raises(InputError, match=r"grid: 64 \(shipped 32\)"):
        make_reconstructor(StereoHOReconstructionConfig(stereoho={"grid": 64, "patch": 8}))


def test_missing_shipped_weights_name_the_config_key(tmp_path, monkeypatch) -> None:
    from perception.config import StereoHOReconstructionConfig

    monkeypatch.setattr(backend_mod, "SHIPPED_WEIGHTS", tmp_path / "nothing.pt")
    with pytest.raises(InputError, match=r"set perception\.reconstruction\.weights"):
        make_reconstructor(StereoHOReconstructionConfig())


def test_the_shipped_weights_load_and_reconstruct_a_cell_scene() -> None:
    """The committed stereoho.pt itself: loads from the default config and reconstructs a held-out cell scene."""
    from handover.config import load_config
    from sim.recon_eval import bench_scenes
    from sim.training_scenes import CellRenderer

    assert backend_mod.SHIPPED_WEIGHTS.is_file() and backend_mod.SHIPPED_WEIGHTS.stat().st_size <= 25 * 2**20
    cfg = load_config(None, ["perception.reconstruction.type=stereoho"])
    assert cfg.perception.reconstruction.weights == ""
    rec = make_reconstructor(cfg.perception.reconstruction)
    r = CellRenderer(640, 480)
    try:
        sc = bench_scenes(r, per_object=1, empty=0, objects=("beer_cup",))[0]
    finally:
        r.close()
    raw = rec.predictor.predict([backend_mod.prepare_view(rec.model_cfg, sc.images[v], sc.hand_masks[v], sc.object_masks[v],
                                                          sc.calibs[v], sc.T_base_wrist, rec.predictor.cells) for v in range(2)])
    # Trained: the object it predicts lies on the palm, where the beer cup stands (wrist x 2-8 cm, z above the palm).
    assert raw["object"].shape[0] > 50
    c = raw["object"].mean(axis=0)
    assert 0.0 < c[0] < 0.1 and 0.02 < c[2] < 0.15 and abs(c[1]) < 0.04, c
