"""RecGen: shapes through every path, pose round trips, determinism, checkpoints, overfitting."""

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from real2sim.recgen.model import RecGen, RecGenConfig
from real2sim.recgen.pose import PoseNormaliser, decode_pose, encode_pose, matrix_to_6d, rotation_6d_to_matrix

TINY = RecGenConfig(name="test", resolution=8, crop=32, width=32, depth=2, heads=2)


@pytest.fixture(autouse=True)
def one_torch_thread():
    """These models are tiny: one thread is as fast, and torch's thread pool spinning against other
    work on a loaded 2-core machine made the learning tests 3-6x slower (minutes instead of seconds)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _batch(B=4, V=2, cfg=TINY, seed=0):
    g = torch.Generator().manual_seed(seed)
    S, R = cfg.crop, cfg.resolution
    occ = torch.zeros(B, 1, R, R, R)
    for i in range(B):  # boxes of different sizes
        a = 1 + i % 3
        occ[i, 0, a:R - a, 2:R - 2, a:R - 1] = 1.0
    return {
        "occupancy": occ,
        "rgb": torch.rand(B, V, 3, S, S, generator=g),
        "mask": (torch.rand(B, V, 1, S, S, generator=g) > 0.5).float(),
        "pointmap": torch.randn(B, V, 3, S, S, generator=g),
        "pose": torch.randn(B, V, 10, generator=g),
        "colour": torch.randint(0, 256, (B, 3, R, R, R), generator=g, dtype=torch.uint8),
        "view_valid": torch.tensor([[True, i % 2 == 0] for i in range(B)])[:, :V],
    }


def test_6d_round_trip_and_gram_schmidt():
    R = torch.tensor(Rotation.random(16, random_state=0).as_matrix(), dtype=torch.float32)
    torch.testing.assert_close(rotation_6d_to_matrix(matrix_to_6d(R)), R, atol=1e-5, rtol=0)
    M = rotation_6d_to_matrix(torch.randn(16, 6))
    torch.testing.assert_close(M @ M.transpose(-1, -2), torch.eye(3).expand(16, 3, 3), atol=1e-5, rtol=0)
    assert torch.all(torch.linalg.det(M) > 0.999)


def test_pose_encode_and_normalise_round_trip():
    R = torch.tensor(Rotation.random(32, random_state=1).as_matrix(), dtype=torch.float32)
    t, s = torch.randn(32, 3), torch.rand(32) + 0.5
    vec = encode_pose(R, t, s)
    norm = PoseNormaliser.fit(vec)
    z = norm.normalise(vec)
    torch.testing.assert_close(z.mean(0), torch.zeros(10), atol=1e-5, rtol=0)
    R2, t2, s2 = decode_pose(norm.denormalise(z))
    torch.testing.assert_close(R2, R, atol=1e-4, rtol=0)
    torch.testing.assert_close(t2, t, atol=1e-5, rtol=0)
    torch.testing.assert_close(s2, s, atol=1e-5, rtol=0)
    again = PoseNormaliser.from_state(norm.state())
    torch.testing.assert_close(again.normalise(vec), z)


def test_shapes_through_every_path():
    model = RecGen(TINY)
    b = _batch()
    mean, logvar = model.vae.encode(b["occupancy"])
    assert mean.shape == (4, TINY.latent_channels, 2, 2, 2) == logvar.shape
    assert model.vae.decode(mean).shape == (4, 1, 8, 8, 8)
    cond = model.conditions(b)
    assert cond.shape == (4, 2 * (TINY.crop // 8) ** 2, TINY.width)
    v_lat, v_pose = model.flow(mean, b["pose"], torch.rand(4), cond)
    assert v_lat.shape == mean.shape and v_pose.shape == (4, 2, 10)
    loss, parts = model.flow_loss(b)
    assert loss.ndim == 0 and set(parts) == {"loss_shape", "loss_pose"}
    logits, pose = model.sample({k: b[k][:2, :1] for k in ("rgb", "mask", "pointmap", "view_valid")}, steps=3)
    assert logits.shape == (2, 1, 8, 8, 8) and pose.shape == (2, 1, 10)
    # stage 2: packing is lossless, conditions = per view (patches + its pose token)
    assert torch.equal(model.appearance._unpack(model.appearance._pack(b["colour"].float()), 3), b["colour"].float())
    cond2 = model.appearance.conditions(b, b["pose"], b["view_valid"])
    assert cond2[0].shape == (4, 2 * ((TINY.crop // 8) ** 2 + 1), TINY.width) and cond2[1].shape == (4, TINY.width)
    assert model.appearance(b["colour"].float(), b["occupancy"], torch.rand(4), cond2).shape == (4, 3, 8, 8, 8)
    assert model.appearance_loss(b).ndim == 0
    small = {k: b[k][:2, :1] for k in ("rgb", "mask", "pointmap", "view_valid")}
    colour = model.sample_appearance(small, torch.sigmoid(logits), pose, steps=3)
    assert colour.shape == (2, 3, 8, 8, 8) and float(colour.min()) >= 0 and float(colour.max()) <= 1


def test_sampler_deterministic_per_seed():
    model = RecGen(TINY).eval()
    b = {k: v[:1] for k, v in _batch().items()}
    a1 = model.sample(b, steps=4, seed=3)
    a2 = model.sample(b, steps=4, seed=3)
    a3 = model.sample(b, steps=4, seed=4)
    torch.testing.assert_close(a1[0], a2[0])
    torch.testing.assert_close(a1[1], a2[1])
    assert not torch.allclose(a1[1], a3[1])


def test_checkpoint_round_trip(tmp_path):
    from real2sim.recgen.train import load_checkpoint, save_checkpoint

    model = RecGen(TINY).eval()
    model.latent_scale.fill_(0.37)
    norm = PoseNormaliser(torch.randn(10), torch.rand(10) + 0.1)
    save_checkpoint(tmp_path / "checkpoint.safetensors", model, norm)
    loaded, norm2 = load_checkpoint(tmp_path / "checkpoint.safetensors")
    assert loaded.cfg == TINY and float(loaded.latent_scale) == pytest.approx(0.37)
    torch.testing.assert_close(norm2.mean, norm.mean)
    b = {k: v[:1] for k, v in _batch().items()}
    for x, y in zip(model.sample(b, steps=2), loaded.sample(b, steps=2)):
        torch.testing.assert_close(x, y)


def test_overfits_a_batch_of_four():
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, cond_dropout=0.0, second_view_dropout=0.0)
    model = RecGen(cfg)
    b = _batch(cfg=cfg)
    opt = torch.optim.AdamW(model.vae.parameters(), lr=3e-3)
    for _ in range(150):
        loss = model.vae.loss(b["occupancy"], kl_weight=0.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():  # as training does: freeze the VAE, unit-scale its latents
        b["latent"] = model.vae.encode(b["occupancy"])[0]
        model.latent_scale.fill_(float(b["latent"].std()))
    opt = torch.optim.AdamW(model.flow.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(0)
    first = None
    for step in range(400):
        g.manual_seed(step % 4)  # a fixed set of noise draws: the loss can go to ~0
        loss, _ = model.flow_loss(b, g)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = np.mean([float(model.flow_loss(b, torch.Generator().manual_seed(k))[0]) for k in range(4)])
    assert final < first / 10, (first, final)


def test_stage2_overfits_and_uses_the_pose():
    """The appearance flow fits colours that depend on the pose alone (identical images)."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(TINY, cond_dropout=0.0, second_view_dropout=0.0)
    model = RecGen(cfg)
    b = _batch(V=1, cfg=cfg)  # one view: the pose of that view is what differs
    for key in ("rgb", "mask", "pointmap"):
        b[key] = b[key][:1].expand_as(b[key]).clone()  # identical images: only the pose differs
    b["occupancy"] = torch.ones_like(b["occupancy"])
    b["colour"] = torch.zeros_like(b["colour"])
    b["colour"][0, 0] = b["colour"][1, 1] = b["colour"][2, 2] = 255  # red, green, blue, black
    opt = torch.optim.AdamW(model.appearance.parameters(), lr=3e-3)
    g = torch.Generator()
    first = None
    for step in range(500):
        g.manual_seed(step % 4)
        loss = model.appearance_loss(b, g)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        final = np.mean([float(model.appearance_loss(b, torch.Generator().manual_seed(k))) for k in range(4)])
    assert final < first / 10, (first, final)
    swapped = dict(b, pose=b["pose"].roll(1, dims=0))  # each sample given another's pose
    with torch.no_grad():
        wrong = np.mean([float(model.appearance_loss(swapped, torch.Generator().manual_seed(k))) for k in range(4)])
    assert wrong > 3 * final, (final, wrong)  # the colours come from the pose


def test_recgen_backend_runs_through_the_build(tmp_path):
    """The backend plumbing end to end with a model whose decoder says 'occupied' everywhere."""
    import json

    from conftest import make_capture

    from real2sim.cli import main
    from real2sim.recgen.train import save_checkpoint

    model = RecGen(dataclasses.replace(TINY, crop=32)).eval()
    with torch.no_grad():
        model.vae.decoder[-1].bias.fill_(5.0)
        model.appearance_steps.fill_(1)  # stage 2 runs (untrained: any colours)
    norm = PoseNormaliser(torch.tensor([1, 0, 0, 0, 1, 0, 0, 0, 0, np.log(0.8)], dtype=torch.float32),
                          torch.full((10,), 0.05))
    ckpt = tmp_path / "run" / "checkpoint.safetensors"
    save_checkpoint(ckpt, model, norm)
    capture = make_capture(tmp_path)
    out = tmp_path / "out"
    assert main(["build", str(capture), "--out", str(out), "--reconstructor", "recgen", "--recon.checkpoint", str(ckpt),
                 "--recon.samples", "2", "--recon.steps", "2", "--recon.appearance", "--recon.appearance-steps",
                 "2", "--no-cache", "--no-preview-image"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["objects"]) == 2
    for obj in manifest["objects"]:
        assert obj["reconstructor"] == "recgen"
        assert len(obj["hypotheses"]) == 6  # 2 seeds × 1 view, each also registered, then at rest
        assert obj["selected_hypothesis"].startswith("seed") and obj["selected_hypothesis"].endswith("_rested")


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    from real2sim.errors import Real2SimError
    from real2sim.recgen.train import load_checkpoint

    with pytest.raises(Real2SimError, match="RecGen checkpoint not found"):
        load_checkpoint(tmp_path / "nope.safetensors")


def test_dinov2_image_encoder_from_a_local_checkpoint(tmp_path):
    """A (tiny, random) DINOv2 saved locally becomes the frozen image encoder; not in the checkpoint."""
    from transformers import Dinov2Config, Dinov2Model

    from real2sim.errors import Real2SimError
    from real2sim.recgen.train import load_checkpoint, save_checkpoint

    dino = tmp_path / "dinov2"
    Dinov2Model(Dinov2Config(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                             image_size=56, patch_size=14)).save_pretrained(dino)
    cfg = dataclasses.replace(TINY, dinov2=str(dino))
    model = RecGen(cfg)
    b = _batch(cfg=cfg)
    assert model.conditions(b).shape == (4, 2 * (TINY.crop // 8) ** 2, TINY.width)
    assert not any("dinov2" in k or "embeddings" in k for k in model.state_dict())
    assert all(not p.requires_grad for p in model.flow.condition.dinov2.parameters())
    loss, _ = model.flow_loss(b)
    loss.backward()
    assert model.flow.condition.image.weight.grad is not None
    model.eval()
    save_checkpoint(tmp_path / "run" / "checkpoint.safetensors", model, PoseNormaliser(torch.zeros(10), torch.ones(10)))
    loaded, _ = load_checkpoint(tmp_path / "run" / "checkpoint.safetensors")
    small = {k: b[k][:1] for k in ("rgb", "mask", "pointmap", "view_valid")}
    torch.testing.assert_close(model.sample(small, steps=2)[1], loaded.sample(small, steps=2)[1])
    with pytest.raises(Real2SimError, match="DINOv2 weights not found"):
        RecGen(dataclasses.replace(TINY, dinov2=str(tmp_path / "absent")))


def test_train_cli_writes_a_resumable_run(tmp_path):
    """`real2sim synth` → `real2sim train` (all three phases) → resume → a loadable checkpoint."""
    import json

    import yaml
    from conftest import REPO

    from real2sim.cli import main
    from real2sim.recgen.train import load_checkpoint

    spec = yaml.safe_load((REPO / "scenes" / "recgen_train.yaml").read_text())
    spec["image"] = {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0}
    spec["distractors"]["count"] = [1, 2]
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    data, run = tmp_path / "data", tmp_path / "run"
    assert main(["synth", str(tmp_path / "spec.yaml"), "--out", str(data), "--scenes", "1", "--seed", "3"]) == 0
    args = ["train", "--data", str(data), "--out", str(run), "--vae-steps", "2", "--flow-steps", "2", "--batch", "2"]
    assert main(args + ["--appearance-steps", "1"]) == 0
    assert main(args + ["--appearance-steps", "3"]) == 0  # resumes: two more stage-2 steps
    config = json.loads((run / "config.json").read_text())
    assert config["training"]["steps_done"] == 7 and config["model"]["name"] == "cpu-small"
    assert (run / "losses.png").stat().st_size > 0 and (run / "state.pt").is_file()
    model, _ = load_checkpoint(run / "checkpoint.safetensors")
    assert int(model.appearance_steps) == 3
    assert main(["train", "--data", str(tmp_path / "nothing"), "--out", str(run)]) == 2


def test_build_cache_key_follows_the_checkpoint_contents(tmp_path):
    """Retraining into the same run directory must not reuse reconstructions of the old weights."""
    import os

    from real2sim.config import BuildConfig, ReconConfig
    from real2sim.pipeline import object_cache_key
    from real2sim.recgen.train import save_checkpoint

    ckpt = tmp_path / "run" / "checkpoint.safetensors"
    model, norm = RecGen(TINY), PoseNormaliser(torch.zeros(10), torch.ones(10))
    save_checkpoint(ckpt, model, norm)
    config = BuildConfig(capture=tmp_path, reconstructor="recgen", recon=ReconConfig(checkpoint=ckpt))
    first = object_cache_key([], config)
    model.latent_scale.fill_(2.0)
    save_checkpoint(ckpt, model, norm)
    os.utime(ckpt, ns=(1, 1))  # whatever the clock says
    assert object_cache_key([], config) != first


def test_training_reads_depth_as_the_build_does(tmp_path, monkeypatch):
    """RecGen trains on the inputs it sees at inference: its views come through `load_capture`, so
    saturated depth (65535) is no measurement for training as for `real2sim build`."""
    import yaml
    from conftest import REPO
    from PIL import Image

    from real2sim.capture import SATURATED_DEPTH, find_split, list_scenes, load_capture
    from real2sim.recgen import data
    from real2sim.synth.generate import generate
    from real2sim.synth.spec import load_spec

    spec = yaml.safe_load((REPO / "scenes" / "recgen_train.yaml").read_text())
    spec["image"] = {"width": 160, "height": 120, "fx": 150.0, "fy": 150.0}
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    generate(load_spec(tmp_path / "spec.yaml"), tmp_path / "data", 1, 3, 1, False)
    scene = list_scenes(find_split(tmp_path / "data"))[0]
    depth_path = load_capture(scene).views[0].depth_file
    raw = np.asarray(Image.open(depth_path)).copy()
    rows, cols = np.nonzero(raw)
    raw[rows[::3], cols[::3]] = SATURATED_DEPTH
    Image.fromarray(raw).save(depth_path)
    at_inference = load_capture(scene).views[0].depth

    seen = []
    view_inputs = data.view_inputs
    monkeypatch.setattr(data, "view_inputs",
                        lambda rgb, depth, *a, **k: seen.append(depth) or view_inputs(rgb, depth, *a, **k))
    tensors = data.build_dataset(tmp_path / "data", TINY, seed=0)
    assert bool(tensors["view_valid"].any())
    assert np.array_equal(seen[0], at_inference) and float(seen[0].max()) < 6.5
