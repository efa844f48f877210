"""Export of the actor (TorchScript, ONNX), the artifact runtimes and ``orbit bench policy``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from orbit_cli.export import sim_images
from orbit_cli.main import build_parser
from orbit_policy.checkpoint import save_policy
from orbit_policy.config import PolicyConfig
from orbit_policy.controller import PolicyController, load_controller
from orbit_policy.export import ExportError, export_policy, load_artifact, sidecar_path
from orbit_policy.nets import Actor
from orbit_policy.observation import IMAGE_ONLY, OBSERVATION

TOLERANCE = 1e-5


ALL_KEYS = tuple(OBSERVATION)


def make_checkpoint(path: Path, recurrent: str = "none", inputs: tuple[str, ...] = IMAGE_ONLY,
                    ) -> Path:
    """A policy file with freshly initialised (random) weights (the Orbit and the Chase
    declared when it takes the shot type)."""
    torch.manual_seed(0)
    shots = {"orbit": {}, "chase": {"angle_deg": 0.0}} if "shot_type" in inputs else {}
    cfg = PolicyConfig(recurrent=recurrent, inputs=inputs, shots=shots)
    save_policy(path, Actor(cfg), cfg, scene={"name": "test"})
    return path


@pytest.fixture(scope="module")
def images() -> np.ndarray:
    """Real camera images of the paper scene."""
    frames = sim_images("paper", 8)
    assert frames.shape[1:] == (84, 84, 3) and len(frames) >= 4
    assert frames.std() > 5  # not blank: the scene is in view
    return frames


@pytest.mark.parametrize("recurrent", ["none", "gru", "lstm"])
@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_export_matches_torch_on_sim_images(tmp_path: Path, images: np.ndarray, fmt: str,
                                            recurrent: str) -> None:
    ckpt = make_checkpoint(tmp_path / "p.safetensors", recurrent)
    out = tmp_path / f"policy.{fmt}"
    side = export_policy(ckpt, fmt, out, images, "sim:paper")
    assert side["check"]["max_abs_diff"] < TOLERANCE
    assert json.loads(sidecar_path(out).read_text()) == side
    assert side["config"]["recurrent"] == recurrent and side["scene"] == {"name": "test"}
    assert len(side["source"]["file_sha256"]) == 64

    ref = PolicyController.from_checkpoint(ckpt)
    art = load_artifact(out, fmt, threads=1)
    view = images[0].copy()
    view.flags.writeable = False  # decode_image hands out read-only views
    for _ in range(2):  # the second pass checks that reset clears the recurrent state
        got = [art.act({"image": img}) for img in (view, *images[1:])]
        want = [ref.act({"image": img}) for img in images]
        np.testing.assert_allclose(got, want, atol=TOLERANCE)
        assert got[0].shape == (3,) and got[0].dtype == np.float64
        art.reset()
        ref.reset()


def test_artifact_checks(tmp_path: Path, images: np.ndarray) -> None:
    ckpt = make_checkpoint(tmp_path / "p.safetensors")
    out = tmp_path / "policy.onnx"
    export_policy(ckpt, "onnx", out, images[:2])
    with pytest.raises(ExportError, match="not torchscript"):
        load_artifact(out, "torchscript")
    with pytest.raises(ExportError, match="needs the path"):
        load_controller(None, "onnx")
    with pytest.raises(ExportError, match="uint8"):
        export_policy(ckpt, "onnx", tmp_path / "x.onnx", images.astype(np.float32))
    out.write_bytes(out.read_bytes() + b"\0")
    with pytest.raises(ExportError, match="sha256"):
        load_artifact(out, "onnx")
    sidecar_path(out).unlink()
    with pytest.raises(ExportError, match="no sidecar"):
        load_artifact(out, "onnx")


def test_orbit_export_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ckpt = make_checkpoint(tmp_path / "p.safetensors")
    out = tmp_path / "p.pt"
    args = build_parser().parse_args(["export", "--checkpoint", str(ckpt), "--format",
                                      "torchscript", "--out", str(out)])
    assert args.func(args) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["source"] == "sim:paper" and line["max_abs_diff"] < TOLERANCE
    assert load_artifact(out, "torchscript").cfg == PolicyConfig()
    missing = build_parser().parse_args(["export", "--checkpoint", str(tmp_path / "nope"),
                                         "--format", "onnx", "--out", str(tmp_path / "n.onnx")])
    assert missing.func(missing) == 2
    assert "no such file" in capsys.readouterr().err


def test_bench_policy_reports_every_backend() -> None:
    from orbit_cli.bench_policy import bench_policy

    assert build_parser().parse_args(["bench", "policy"]).what == "policy"
    result = bench_policy(steps=30)
    assert set(result["backends"]) == {"torch", "onnx", "torchscript"}
    for stats in result["backends"].values():
        assert 0 < stats["p50_ms"] <= stats["p99_ms"]
    assert all(d < TOLERANCE for d in result["export_max_abs_diff"].values())
    json.dumps(result)


def _observations(images: np.ndarray) -> list[dict[str, np.ndarray]]:
    """Each image with values of every vector key (seeded)."""
    rng = np.random.default_rng(1)
    return [{"image": img, "shot": np.array([-6.0, 2.5, 2.0], np.float32) * rng.uniform(0.5, 1.5),
             "shot_lag": rng.uniform(-3, 3, 1).astype(np.float32),
             "altitude": rng.uniform(1, 5, 1).astype(np.float32),
             "velocity": rng.uniform(-2, 2, 3).astype(np.float32),
             "heading": np.array([0.6, 0.8], np.float32),
             "shot_type": np.array([0.0, 1.0, rng.uniform(-90, 90)], np.float32)}
            for img in images]


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_an_artifact_has_one_named_input_per_key(tmp_path: Path, images: np.ndarray,
                                                 fmt: str) -> None:
    ckpt = make_checkpoint(tmp_path / "p.safetensors", "gru", ALL_KEYS)
    out = tmp_path / f"policy.{fmt}"
    side = export_policy(ckpt, fmt, out, images, "sim:paper")
    assert side["check"]["max_abs_diff"] < TOLERANCE
    assert list(side["inputs"]) == [*ALL_KEYS, "h_in"]
    assert side["inputs"]["shot"] == ["B", 3] and side["inputs"]["image"] == ["B", 84, 84, 3]
    assert side["inputs"]["shot_type"] == ["B", 3]  # the Orbit and the Chase, one parameter
    ref, art = PolicyController.from_checkpoint(ckpt), load_artifact(out, fmt, threads=1)
    obs = _observations(images)
    got, want = [art.act(o) for o in obs], [ref.act(o) for o in obs]
    np.testing.assert_allclose(got, want, atol=TOLERANCE)
    changed = {**obs[0], "shot": obs[0]["shot"] * -1}  # the inputs matter, by name
    art.reset()
    assert np.abs(art.act(changed) - got[0]).max() > 1e-6
    for controller in (ref, art):
        with pytest.raises(ValueError, match="shot_lag"):
            controller.act({k: v for k, v in obs[0].items() if k != "shot_lag"})


def test_onnx_inputs_are_named_with_a_dynamic_batch_axis(tmp_path: Path,
                                                          images: np.ndarray) -> None:
    import onnxruntime as ort

    ckpt = make_checkpoint(tmp_path / "p.safetensors", "none", ("image", "shot", "shot_lag"))
    out = tmp_path / "policy.onnx"
    export_policy(ckpt, "onnx", out, images)
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image", "shot", "shot_lag"]
    obs = _observations(images)
    batch = {k: np.stack([o[k] for o in obs]) for k in ("image", "shot", "shot_lag")}
    (actions,) = session.run(None, batch)
    ref = PolicyController.from_checkpoint(ckpt)
    np.testing.assert_allclose(actions, [ref.act(o) for o in obs], atol=TOLERANCE)
