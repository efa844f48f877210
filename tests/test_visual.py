"""Visual robustness (docs/visual.md): appearance randomisation in the sim, training-time
augmentation, the appearance tracker and ``orbit eval --appearance``."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from typing import NamedTuple

import cv2
import numpy as np
import pytest
import torch

from orbit_cli.main import build_parser, main
from orbit_cli.suite import SuiteConfig, run_suite
from orbit_policy.appearance_tracker import AppearanceTracker
from orbit_policy.tracker import TrackerConfig, YawTracker, make_tracker
from orbit_sim.appearance import (
    BLUE_PERSON,
    PRESETS,
    AppearanceConfig,
    CameraEffects,
    random_appearance,
    with_preset,
)
from orbit_sim.env import OrbitEnv
from orbit_sim.generator import GeneratorConfig, generate_scene
from orbit_sim.scene import (
    SCENES_DIR,
    SceneError,
    find_calibration,
    load_scene,
    scene_from_dict,
    scene_to_toml,
)
from orbit_sim.visual_suite import visual_suite
from orbit_sim.world import World
from orbit_trainer.augment import BLUR_KERNEL, PAD, augment, augment_images, gaussian_blur
from orbit_trainer.config import DDPGConfig
from orbit_trainer.ddpg import DDPGAgent

VISUAL_SUITE = SCENES_DIR / "suite_visual"
POSES = [((0.0, 0.0, 2.5), 0.785), ((0.0, 20.0, 2.5), -0.6), ((10.0, 4.0, 3.0), 1.57)]
TODAY = [("f4e895bf20904557", "97822fe582c6e7a2"), ("bcf5f31bbbc72c5b", "2e5474d8ecec6155"),
         ("1942b6f0da2392ac", "dca2d8cf1320897b")]
"""sha256 prefixes of the paper scene's rgb and segmentation at POSES, from the renderer as it
was before appearance randomisation existed."""


@pytest.fixture(scope="module")
def paper():
    return load_scene("paper")


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


def _renders(scene, poses=POSES):
    world = World(scene)
    try:
        return [world.render(np.array(q), yaw) for q, yaw in poses]
    finally:
        world.close()


# --- appearance in the sim ----------------------------------------------------------------

@pytest.mark.parametrize("look", [None, AppearanceConfig()])
def test_todays_look_renders_bit_identical(paper, look):
    scene = dataclasses.replace(paper, appearance=look)
    got = [(_sha(rgb), _sha(seg.astype(np.int32))) for rgb, seg in _renders(scene)]
    assert got == TODAY


def test_appearance_table_round_trips_and_is_checked(paper):
    look = random_appearance(np.random.default_rng(4))
    scene = dataclasses.replace(paper, appearance=look)
    back = scene_from_dict(tomllib.loads(scene_to_toml(scene)))
    assert back.appearance == look
    assert scene_from_dict(tomllib.loads(scene_to_toml(paper))).appearance is None
    data = tomllib.loads(scene_to_toml(scene))
    for field, bad, message in [("blur", 4, "odd"), ("subject", "dog", "one of"),
                                ("exposure", 0.0, "> 0"), ("shadow", 1, "true or false"),
                                ("box_colors", [[2.0, 0.0, 0.0]], r"\[0, 1\]")]:
        broken = {**data, "appearance": {**data["appearance"], field: bad}}
        with pytest.raises(SceneError, match=rf"appearance\.{field}.*{message}"):
            scene_from_dict(broken)


def test_randomisation_is_seeded_and_reproducible(paper):
    draw = random_appearance(np.random.default_rng(7))
    assert draw == random_appearance(np.random.default_rng(7))
    assert draw != random_appearance(np.random.default_rng(8))
    noisy = dataclasses.replace(draw, noise_std=8.0)
    scene = dataclasses.replace(paper, appearance=noisy)
    a, b = _renders(scene), _renders(scene)
    for (rgb_a, seg_a), (rgb_b, seg_b) in zip(a, b, strict=True):
        assert np.array_equal(rgb_a, rgb_b) and np.array_equal(seg_a, seg_b)
    other = _renders(dataclasses.replace(scene, appearance=dataclasses.replace(noisy, seed=1)))
    assert not np.array_equal(a[0][0], other[0][0])


def test_camera_effects_change_the_image_never_the_segmentation(paper):
    effects = AppearanceConfig(exposure=0.6, white_balance=(1.1, 1.0, 0.9),
                               color_cast=(-20.0, 0.0, 30.0), blur=5, noise_std=25.0)
    plain = _renders(paper)
    seen = _renders(dataclasses.replace(paper, appearance=effects))
    for (rgb, seg), (rgb_fx, seg_fx) in zip(plain, seen, strict=True):
        assert np.array_equal(seg, seg_fx)
        assert np.abs(rgb.astype(int) - rgb_fx).mean() > 10


def test_camera_effects_are_the_documented_maps():
    img = np.full((84, 84, 3), 100, np.uint8)
    out = CameraEffects(AppearanceConfig(exposure=1.4, color_cast=(-20.0, 0.0, 30.0)), 84)(img)
    assert out[0, 0].tolist() == [120, 140, 170]
    assert np.array_equal(CameraEffects(AppearanceConfig(), 84)(img), img)
    noisy = CameraEffects(AppearanceConfig(noise_std=10.0), 84)(img).astype(float)
    assert 8.5 < noisy.std() < 11.5 and abs(noisy.mean() - 100) < 1


def test_person_subject_is_one_segmentation_id_and_not_a_cylinder(paper):
    person = dataclasses.replace(paper, appearance=AppearanceConfig(**BLUE_PERSON))
    world = World(person)
    try:
        q, yaw = np.array([4.0, 10.0, 1.0]), 0.0  # level with the subject, 6 m away
        rgb, seg = world.render(q, yaw)
        _, _, w, h = world.target_box(seg)
        assert set(np.unique(seg)) <= {-1, world.target_id, *world.box_ids}
        mask = seg == world.target_id
        assert h >= 10 and w >= 4
        rows = mask.sum(axis=1)[mask.any(axis=1)]
        assert rows.max() > 1.5 * rows.min()  # shoulders, neck, legs: not one width
        seen = rgb[mask].astype(int)
        assert (seen[:, 2] > seen[:, 0] + 40).any()  # its blue top: no orange needed
    finally:
        world.close()
    assert person.calibration_key() != paper.calibration_key()
    assert find_calibration(person) is not None  # shipped


def test_distractors_are_seen_but_not_hit(paper):
    scene = dataclasses.replace(paper, appearance=AppearanceConfig(distractors=6, seed=3))
    world, plain = World(scene), World(paper)
    try:
        assert len(world.distractor_ids) == 6
        q = np.array([10.0, 3.0, 2.5])
        assert np.array_equal(world.lidar(q, 0.0), plain.lidar(q, 0.0))
        seen = set()
        for k in range(8):
            seen |= set(np.unique(world.render(q, 2 * math.pi * k / 8)[1]))
        assert seen & set(world.distractor_ids)
    finally:
        world.close()
        plain.close()


def test_generator_draws_appearance_only_when_asked():
    plain, looks = generate_scene(5), generate_scene(5, GeneratorConfig(appearance=True))
    assert plain.appearance is None and looks.appearance is not None
    assert (plain.camera.tracker, looks.camera.tracker) == ("color", "appearance")
    assert dataclasses.replace(looks, appearance=None, calibration=None,
                               camera=plain.camera) == dataclasses.replace(plain, calibration=None)
    assert looks == generate_scene(5, GeneratorConfig(appearance=True))
    half = GeneratorConfig(appearance=True, appearance_share=0.5)
    mixed = [generate_scene(seed, half) for seed in range(12)]
    plain_ones = [s for s in mixed if s.appearance is None]
    assert 0 < len(plain_ones) < len(mixed)
    assert all(s.camera.tracker == "color" for s in plain_ones)
    for seed, scene in enumerate(mixed):  # a drawn look is the one the full share draws
        if scene.appearance is not None:
            assert scene == generate_scene(seed, GeneratorConfig(appearance=True))
    assert looks.calibration is not None


# --- augmentation -------------------------------------------------------------------------

def _images(seed: int = 0, lead: tuple[int, ...] = (6,)) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (*lead, 84, 84, 3), generator=g, dtype=torch.uint8)


@pytest.mark.parametrize("names", [("shift",), ("blur",), ("color",), ("noise",),
                                   ("shift", "blur", "color", "noise")])
def test_augment_is_seeded_and_keeps_shape_and_dtype(names):
    x = _images(lead=(4, 2))
    a = augment(x, names, torch.Generator().manual_seed(1))
    b = augment(x, names, torch.Generator().manual_seed(1))
    c = augment(x, names, torch.Generator().manual_seed(2))
    assert a.shape == x.shape and a.dtype == torch.uint8
    assert torch.equal(a, b) and not torch.equal(a, c) and not torch.equal(a, x)


def test_augment_disabled_is_the_identity_and_names_are_checked():
    x = _images()
    assert augment(x, ()) is x
    with pytest.raises(ValueError, match="unknown augmentation"):
        augment(x, ("flip",))
    with pytest.raises(ValueError, match="uint8"):
        augment(x.float(), ("shift",))
    with pytest.raises(ValueError, match="unknown augmentation"):
        DDPGConfig(augment=("flip",))
    assert DDPGConfig.from_dict({"augment": ["shift", "noise"]}).augment == ("shift", "noise")


def test_shift_is_a_translation_with_replicated_edges():
    x = _images(lead=(16,))
    y = augment(x, ("shift",), torch.Generator().manual_seed(3))
    for img, out in zip(x, y, strict=True):
        found = [(dy, dx) for dy in range(-PAD, PAD + 1) for dx in range(-PAD, PAD + 1)
                 if torch.equal(out, img[(torch.arange(84) + dy).clamp(0, 83)][
                     :, (torch.arange(84) + dx).clamp(0, 83)])]
        assert len(found) == 1


def test_blur_is_opencvs_gaussian_of_each_images_sigma():
    """``blur`` at σ 1.1 (the ``blur5`` preset's) and 0.4 is cv2.GaussianBlur's within a
    rounding level; σ -> 0 leaves the image as it was; a constant image stays constant."""
    x = _images(lead=(2,))
    y = gaussian_blur(x, torch.tensor([[1.1], [0.4]]))
    for img, out, sigma in zip(x.numpy(), y.numpy(), (1.1, 0.4), strict=True):
        ref = cv2.GaussianBlur(img, (BLUR_KERNEL, BLUR_KERNEL), sigma)
        assert np.abs(out.astype(int) - ref).max() <= 1
    assert torch.equal(gaussian_blur(x, torch.zeros(2, 1)), x)
    flat = torch.full((1, 84, 84, 3), 77, dtype=torch.uint8)
    assert torch.equal(gaussian_blur(flat, torch.tensor([[1.5]])), flat)


def test_a_sequences_frames_share_their_draw_and_sequences_differ():
    """(B, T, H, W, 3): each window's T frames are shifted and colour-jittered as one (DrQ's
    frame stack), while the windows draw apart."""
    frame = _images(lead=(1,))[0]
    x = frame.expand(3, 4, 84, 84, 3).contiguous()  # 3 windows of 4 equal frames
    y = augment(x, ("shift", "color"), torch.Generator().manual_seed(5))
    for window in y:
        assert all(torch.equal(f, window[0]) for f in window)
    assert not (torch.equal(y[0, 0], y[1, 0]) and torch.equal(y[1, 0], y[2, 0]))


def test_the_agents_augmented_updates_are_seeded_and_resume():
    """Two agents of one seed make the same augmented updates (their own generator, not
    torch's global one), and a reloaded state draws on as the original does."""
    from tests.test_trainer import TINY, random_batch

    cfg = DDPGConfig(augment=("shift", "color", "noise"))
    a, b = DDPGAgent(TINY, cfg, seed=3), DDPGAgent(TINY, cfg, seed=3)
    torch.manual_seed(0)
    first = a.update(random_batch(8))
    torch.manual_seed(1)  # the global generator does not matter
    assert b.update(random_batch(8)) == first
    state = a.state_dict()
    resumed = DDPGAgent(TINY, cfg, seed=99)
    resumed.load_state_dict(state)
    assert resumed.update(random_batch(8, seed=1)) == a.update(random_batch(8, seed=1))


class _Batch(NamedTuple):
    obs: torch.Tensor
    target_obs: torch.Tensor
    rewards: torch.Tensor
    segmentation: torch.Tensor


def test_augmentation_touches_the_images_only():
    seg = torch.arange(6 * 84 * 84).reshape(6, 84, 84)
    batch = _Batch(_images(1), _images(2), torch.ones(6), seg)
    out = augment_images(batch, ("shift", "color", "noise"))
    assert out.rewards is batch.rewards and out.segmentation is batch.segmentation
    assert not torch.equal(out.obs, batch.obs) and not torch.equal(out.target_obs,
                                                                   batch.target_obs)
    assert augment_images(batch, ()) is batch
    lag = torch.zeros(6)
    keyed = _Batch({"image": _images(1), "shot_lag": lag}, {"image": _images(2)}, batch.rewards,
                   seg)
    out = augment_images(keyed, ("shift",))
    assert out.obs["shot_lag"] is lag and not torch.equal(out.obs["image"], keyed.obs["image"])
    assert out.obs["image"].shape == keyed.obs["image"].shape


def test_train_cli_takes_augment():
    from orbit_cli.main import train_flags

    args = build_parser().parse_args(["train", "--augment", "shift,color"])
    assert train_flags(args)["ddpg"]["augment"] == ("shift", "color")
    assert "augment" not in train_flags(build_parser().parse_args(["train"]))["ddpg"]


# --- the appearance tracker ---------------------------------------------------------------

CAM = TrackerConfig()


def _frame(rng: np.random.Generator, cx: int | None) -> np.ndarray:
    """A noisy two-tone world (sky, ground, a grey box) with a blue person-sized blob at
    column ``cx`` (None: no blob)."""
    img = np.empty((84, 84, 3), np.uint8)
    img[:34] = (176, 200, 228)
    img[34:] = (96, 112, 72)
    img[20:50, 60:75] = (140, 140, 145)
    if cx is not None:
        img[30:46, cx - 2:cx + 3] = (30, 70, 210)
        img[46:56, cx - 2:cx + 3] = (50, 50, 60)
    noise = rng.normal(0, 4, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def test_appearance_tracker_follows_a_moving_non_orange_blob_and_reports_loss():
    rng = np.random.default_rng(0)
    tracker = make_tracker(dataclasses.replace(CAM, kind="appearance"))
    assert isinstance(tracker, AppearanceTracker) and tracker.wants_operator_box
    first = _frame(rng, 30)
    tracker.start(first, (28, 30, 5, 26))
    assert YawTracker(CAM).detect(first) is None  # the orange tracker sees nothing
    for cx in (30, 33, 36, 40, 44, 48, 52, 48, 44, 40):
        det = tracker.detect(_frame(rng, cx))
        assert det is not None
        expected = math.atan(-(2 * (cx + 0.5) / 84 - 1) * math.tan(math.radians(45)))
        assert det.bearing == pytest.approx(expected, abs=0.03)
    yaw = 0.3
    headings = []
    for _ in range(CAM.lost_hold_steps + 3):
        yaw, seen = tracker.update(yaw, _frame(rng, None))
        assert not seen
        headings.append(yaw)
    assert headings[: CAM.lost_hold_steps] == [0.3] * CAM.lost_hold_steps  # hold
    assert headings[-1] != 0.3  # then scan
    yaw, seen = tracker.update(yaw, _frame(rng, 40))
    assert seen  # found again, in the whole image


def test_appearance_tracker_without_an_operator_box_holds_then_scans():
    tracker = AppearanceTracker(CAM)
    tracker.start(_frame(np.random.default_rng(1), 40), (0, 0, 0, 0))
    assert tracker.detect(_frame(np.random.default_rng(2), 40)) is None
    assert make_tracker(CAM).__class__ is YawTracker  # the default stays the colour one


def test_env_starts_the_appearance_tracker_from_the_operator_box(paper):
    scene = dataclasses.replace(paper, appearance=AppearanceConfig(**BLUE_PERSON),
                                camera=dataclasses.replace(paper.camera, tracker="appearance"))
    env = OrbitEnv(scene)
    try:
        env.reset(seed=0, options={"start_index": 1})  # box 0 hides the subject at first
        assert env.tracker._fg is not None  # the operator framed it anyway
        _, _, w, h = env.tracker._box
        assert 0 < w < 10 and 0 < h < 20
    finally:
        env.close()


# --- evaluation under presets and the visual suite ----------------------------------------

def test_presets_layer_over_a_scenes_own_look(paper):
    own = AppearanceConfig(box_colors=((0.5, 0.2, 0.2),), noise_std=3.0)
    noisy = with_preset(own, "noise25")
    assert noisy.noise_std == 25.0 and noisy.box_colors == own.box_colors
    assert set(PRESETS) >= {"noise10", "noise25", "exposure0.6", "exposure1.4", "colorcast",
                            "blur5", "textures", "lighting", "person"}
    person = paper.with_appearance("person")
    assert person.calibration == find_calibration(person) != paper.calibration
    assert paper.with_appearance("blur5").calibration == paper.calibration
    with pytest.raises(KeyError, match="unknown appearance preset"):
        paper.with_appearance("fog")


def test_visual_suite_files_are_what_the_command_writes(tmp_path, capsys):
    assert main(["scenes", "visual-suite", "--out", str(tmp_path)]) == 0
    committed = sorted(p.name for p in VISUAL_SUITE.glob("*.toml"))
    assert committed == sorted(p.name for p in tmp_path.glob("*.toml"))
    for name in committed:
        assert (VISUAL_SUITE / name).read_text() == (tmp_path / name).read_text(), name
    scenes = visual_suite()
    assert all(s.appearance is not None for s, _ in scenes.values())
    assert any(s.appearance.subject == "person" and s.camera.tracker == "appearance"
               for s, _ in scenes.values())


def test_suite_runs_under_a_preset(tmp_path):
    folder = tmp_path / "suite"
    folder.mkdir()
    (folder / "person.toml").write_text((VISUAL_SUITE / "person.toml").read_text())
    seen = []

    def make(scene):
        seen.append(scene.appearance)
        from orbit_mpc.teacher import MPCTeacher

        return MPCTeacher.for_scene(scene)

    report = run_suite(folder, make, SuiteConfig(max_steps=3, progress=False,
                                                 appearance="noise10"), label="mpc")
    assert report["appearance"] == "noise10" and report["episodes"] == 2
    assert seen[0].noise_std == 10.0 and seen[0].subject == "person"  # the file's own look kept


def test_eval_cli_takes_an_appearance_preset(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["eval", "--controller", "mpc", "--appearance", "colorcast", "--max-steps", "3",
                 "--out", str(out)]) == 0
    assert (out / "metrics.json").exists()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "--appearance", "fog"])


def test_bench_reports_the_randomised_render_ratio():
    from orbit_sim.bench import bench_sim

    r = bench_sim(steps=6)
    assert r["render_randomised_cost_ratio"] == pytest.approx(
        r["render_randomised_ms"] / r["render_ms"])


def test_opencv_runs_single_threaded_in_the_sim():
    assert cv2.getNumThreads() == 1


def test_a_scene_with_appearance_rebuilds_from_its_plain_dict(paper):
    scene = dataclasses.replace(paper, appearance=random_appearance(np.random.default_rng(2)),
                                calibration=None)
    assert scene_from_dict(scene.to_dict()) == scene


def test_the_agent_trains_on_augmented_images_only_when_asked(monkeypatch):
    from orbit_policy.config import PolicyConfig
    from orbit_trainer import DDPGAgent, ReplayBatch

    g = torch.Generator().manual_seed(0)
    n, size = 8, 36
    batch = ReplayBatch(
        obs={"image": torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8,
                                    generator=g)},
        actions=torch.zeros(n, 3), mpc_actions=torch.zeros(n, 3), rewards=torch.ones(n),
        next_obs={"image": torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8,
                                         generator=g)},
        terminated=torch.zeros(n))
    seen = []

    def spy(window, names, generator):
        seen.append(names)
        return augment_images(window, names, generator)

    monkeypatch.setattr("orbit_trainer.ddpg.augment_images", spy)
    cfg = PolicyConfig(image_size=size, hidden=64)
    losses = []
    for names in ((), (), ("shift", "noise")):
        agent = DDPGAgent(cfg, DDPGConfig(augment=names), seed=0)
        torch.manual_seed(1)
        losses.append(agent.update(batch)["critic_loss"])
    assert seen == [(), (), ("shift", "noise")]
    assert losses[0] == losses[1] != losses[2]  # deterministic, and the images did change


def test_visual_suite_needs_no_calibration_run(tmp_path, monkeypatch):
    from orbit_cli.suite import suite_scenes

    def refuse(*_args, **_kwargs):
        raise AssertionError("measured a calibration that is shipped")

    monkeypatch.setenv("ORBIT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr("orbit_sim.calibrate.measure", refuse)
    for preset in (None, "person"):
        assert all(s.calibration is not None for s in suite_scenes(VISUAL_SUITE,
                                                                   appearance=preset))
