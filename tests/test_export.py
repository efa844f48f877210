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

TOLERANCE = 1e-5


def make_checkpoint(path: Path, recurrent: str = "none", shot_lag: bool = False) -> Path:
    """A policy file with freshly initialised (random) weights."""
    torch.manual_seed(0)
    cfg = PolicyConfig(recurrent=recurrent, shot_lag=shot_lag)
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
        got = [art.act(img) for img in (view, *images[1:])]
        want = [ref.act(img) for img in images]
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


@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_a_shot_lag_policy_exports_with_the_lag_as_second_input(tmp_path: Path,
                                                                images: np.ndarray,
                                                                fmt: str) -> None:
    ckpt = make_checkpoint(tmp_path / "p.safetensors", "gru", shot_lag=True)
    out = tmp_path / f"policy.{fmt}"
    side = export_policy(ckpt, fmt, out, images, "sim:paper")
    assert side["check"]["max_abs_diff"] < TOLERANCE
    assert list(side["inputs"]) == ["image", "shot_lag", "h_in"]
    ref, art = PolicyController.from_checkpoint(ckpt), load_artifact(out, fmt, threads=1)
    lags = np.linspace(-3.0, 3.0, len(images))
    got = [art.act(img, {"shot_lag": float(lag)}) for img, lag in zip(images, lags, strict=True)]
    want = [ref.act(img, {"shot_lag": float(lag)}) for img, lag in zip(images, lags, strict=True)]
    np.testing.assert_allclose(got, want, atol=TOLERANCE)
    for controller in (ref, art):
        with pytest.raises(ValueError, match="shot_lag"):
            controller.act(images[0])
