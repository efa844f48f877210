"""Export of the actor for onboard use (TorchScript, ONNX) and the runtimes that load it.

An artifact has one named input per observation key of the policy (``PolicyConfig.inputs``,
in the canonical order, :mod:`orbit_policy.observation`), each ``(B, *spec)`` with a dynamic
batch axis B: ``image`` uint8 ``(B, S, S, 3)`` exactly as the policy node decodes it (the
conversion to float and the normalisation baked in), ``shot_lag`` float32 ``(B, 1)`` in rad,
``shot`` float32 ``(B, 3)``, ... It returns the action ``(B, 3)`` in m/s, base_link (output
``action``). A recurrent actor carries its state explicitly: GRU inputs ``h_in`` and outputs
``h_out``, LSTM also ``c_in``/``c_out``, each ``(1, B, hidden)``, zeros at the start of an
episode.

Next to ``PATH`` the export writes ``PATH.json``: format, policy config, scene, the checksums
of the source checkpoint and of the artifact, and the largest absolute difference between the
artifact and the torch actor on the images it was checked with. :func:`load_artifact` reads
both and gives a controller with the interface of :class:`PolicyController` (``act``,
``reset``, ``cfg``, ``meta``); it needs torch for TorchScript and onnxruntime (not torch) for
ONNX, and nothing of the simulator, MPC or trainer.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from orbit_policy.checkpoint import atomic_write, load_policy
from orbit_policy.config import PolicyConfig
from orbit_policy.controller import batch_of
from orbit_policy.nets import Actor
from orbit_policy.observation import OBSERVATION, Observation

FORMATS = ("torchscript", "onnx")
SIDECAR_FORMAT = "orbit-policy-export"
SIDECAR_VERSION = 1
ONNX_OPSET = 17
STATE_NAMES = {"none": (), "gru": ("h",), "lstm": ("h", "c")}
"""Names of the explicit recurrent state tensors per recurrent layer kind."""

Runner = Callable[[dict[str, np.ndarray], list[np.ndarray]],
                  tuple[np.ndarray, list[np.ndarray]]]
"""(inputs by name, one per observation key; recurrent state) -> (action, state)."""


class ExportError(Exception):
    """An artifact cannot be written or read; the text says why."""


class Exportable(nn.Module):
    """The actor as a pure function: (*inputs in ``cfg.inputs`` order, *state) -> action or
    (action, *state_out)."""

    def __init__(self, actor: Actor) -> None:
        super().__init__()
        self.actor = actor.eval()
        self.keys = actor.cfg.inputs

    def forward(self, *args: Tensor) -> Tensor | tuple[Tensor, ...]:
        n = len(self.keys)
        obs, state = dict(zip(self.keys, args[:n], strict=True)), args[n:]
        hidden = None if not state else state[0] if len(state) == 1 else (state[0], state[1])
        action, hidden = self.actor(obs, hidden)
        if hidden is None:
            return action
        return (action, hidden) if isinstance(hidden, Tensor) else (action, *hidden)


def sidecar_path(path: str | os.PathLike[str]) -> Path:
    """The JSON sidecar of artifact ``path``: ``PATH.json``."""
    return Path(f"{os.fspath(path)}.json")


def file_sha256(path: str | os.PathLike[str]) -> str:
    """sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def input_names(cfg: PolicyConfig) -> list[str]:
    """The artifact's inputs in order: one per observation key, then the recurrent state."""
    return [*cfg.inputs, *(f"{n}_in" for n in STATE_NAMES[cfg.recurrent])]


def output_names(cfg: PolicyConfig) -> list[str]:
    """The artifact's outputs: the action, then the recurrent state."""
    return ["action", *(f"{n}_out" for n in STATE_NAMES[cfg.recurrent])]


def zero_state(cfg: PolicyConfig, batch: int = 1) -> list[np.ndarray]:
    """The initial recurrent state of an artifact (empty without a recurrent layer)."""
    return [np.zeros((1, batch, cfg.hidden), np.float32) for _ in STATE_NAMES[cfg.recurrent]]


def dynamic_axes(cfg: PolicyConfig) -> dict[str, dict[int, str]]:
    """The batch axis of every input and output (dim 1 of a recurrent state)."""
    state = {f"{n}_{end}" for n in STATE_NAMES[cfg.recurrent] for end in ("in", "out")}
    return {name: {1 if name in state else 0: "batch"}
            for name in (*input_names(cfg), *output_names(cfg))}


def _write(module: Exportable, cfg: PolicyConfig, fmt: str, out: Path) -> None:
    example = (*(torch.zeros(1, *cfg.input_shape(k),
                             dtype=getattr(torch, OBSERVATION[k].dtype)) for k in cfg.inputs),
               *(torch.from_numpy(z) for z in zero_state(cfg)))
    with warnings.catch_warnings(), torch.no_grad():
        # the encoder's shape checks are constants for the traced fixed shape; the TorchScript
        # deprecation notices concern torch's roadmap, not this artifact
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.simplefilter("ignore", FutureWarning)
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
        warnings.filterwarnings("ignore", message=".*batch_size other than 1.*")  # state is input
        if fmt == "torchscript":
            traced = torch.jit.trace(module, example)
            atomic_write(out, lambda f: torch.jit.save(traced, f))
        else:
            tmp = out.with_name(f".{out.name}.export")
            torch.onnx.export(module, example, str(tmp), dynamo=False, opset_version=ONNX_OPSET,
                              input_names=input_names(cfg), output_names=output_names(cfg),
                              dynamic_axes=dynamic_axes(cfg))
            os.replace(tmp, out)


def _torchscript_runner(path: Path, threads: int | None, keys: tuple[str, ...]) -> Runner:
    if threads is not None:
        torch.set_num_threads(threads)
    module = torch.jit.load(str(path), map_location="cpu").eval()

    def run(inputs: dict[str, np.ndarray], state: list[np.ndarray],
            ) -> tuple[np.ndarray, list[np.ndarray]]:
        args = [inputs[k] for k in keys]
        args = [x if x.flags.writeable and x.flags.c_contiguous else np.array(x, copy=True)
                for x in args]
        with torch.inference_mode():
            out = module(*(torch.from_numpy(x) for x in (*args, *state)))
        outs = (out,) if isinstance(out, Tensor) else out
        return outs[0].numpy(), [x.numpy() for x in outs[1:]]

    return run


def _onnx_runner(path: Path, threads: int | None, state_names: list[str]) -> Runner:
    try:
        import onnxruntime as ort
    except ImportError:
        raise ExportError("backend onnx needs onnxruntime (pip install .[onboard])") from None
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def run(inputs: dict[str, np.ndarray], state: list[np.ndarray],
            ) -> tuple[np.ndarray, list[np.ndarray]]:
        outs = session.run(None, {**inputs, **dict(zip(state_names, state, strict=True))})
        return outs[0], outs[1:]

    return run


def _runner(path: Path, fmt: str, cfg: PolicyConfig, threads: int | None) -> Runner:
    if fmt == "torchscript":
        return _torchscript_runner(path, threads, cfg.inputs)
    return _onnx_runner(path, threads, input_names(cfg)[len(cfg.inputs):])


CHECK_SCALE = {"shot": (8.0, 4.0, 2.0), "altitude": (4.0,), "velocity": (2.0, 2.0, 1.0),
               "heading": (1.0, 1.0), "shot_type": (1.0,)}
"""Spread of the check's values of the vector keys (about their flown range)."""


def check_observations(cfg: PolicyConfig, images: np.ndarray) -> dict[str, np.ndarray]:
    """The check's batch of observations: ``images`` (N, S, S, 3) with, per vector key, values
    spread over its range (the shot lag over [-pi, pi], the others seeded)."""
    n = len(images)
    rng = np.random.default_rng(0)
    out = {"image": np.asarray(images, np.uint8)}
    for k in cfg.vector_inputs:
        if k == "shot_lag":
            out[k] = np.linspace(-np.pi, np.pi, n, dtype=np.float32)[:, None]
        else:
            out[k] = (rng.uniform(-1, 1, (n, *cfg.input_shape(k)))
                      * np.asarray(CHECK_SCALE[k])).astype(np.float32)
    return {k: v for k, v in out.items() if k in cfg.inputs}


def max_abs_diff(actor: Actor, run: Runner, images: np.ndarray) -> float:
    """Largest |artifact - actor| over the actions of ``images`` (N, S, S, 3) (with
    :func:`check_observations` for the vector keys): run in order as one episode (so a
    recurrent state is carried the same way in both), and, without a recurrent layer, also as
    one batch of N (the dynamic batch axis)."""
    cfg = actor.cfg
    obs = check_observations(cfg, images)
    state = zero_state(cfg)
    hidden = None
    worst = 0.0
    with torch.no_grad():
        for i in range(len(images)):
            step = {k: np.ascontiguousarray(v[i:i + 1]) for k, v in obs.items()}
            ref, hidden = actor({k: torch.from_numpy(v) for k, v in step.items()}, hidden)
            got, state = run(step, state)
            worst = max(worst, float(np.max(np.abs(got - ref.numpy()))))
        if cfg.recurrent == "none":
            ref, _ = actor({k: torch.from_numpy(v) for k, v in obs.items()})
            got, _ = run(obs, [])
            worst = max(worst, float(np.max(np.abs(got - ref.numpy()))))
    return worst


def export_policy(checkpoint: str | os.PathLike[str], fmt: str, out: str | os.PathLike[str],
                  images: np.ndarray, image_source: str = "") -> dict[str, Any]:
    """Export ``checkpoint`` as ``fmt`` to ``out``, check it on ``images``, write the sidecar;
    the sidecar dict. ``image_source`` says where the check images came from."""
    if fmt not in FORMATS:
        raise ExportError(f"format must be one of {FORMATS}, got {fmt!r}")
    actor, cfg, meta = load_policy(checkpoint)
    images = np.asarray(images)
    s = cfg.image_size
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1:] != (s, s, 3) \
            or not len(images):
        raise ExportError(f"check images must be uint8 (N, {s}, {s}, 3), got "
                          f"{images.shape} {images.dtype}")
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(Exportable(actor), cfg, fmt, path)
    diff = max_abs_diff(actor, _runner(path, fmt, cfg, None), images)
    names = STATE_NAMES[cfg.recurrent]
    sidecar = {
        "format": SIDECAR_FORMAT,
        "version": SIDECAR_VERSION,
        "artifact_format": fmt,
        "artifact": path.name,
        "artifact_sha256": file_sha256(path),
        "config": cfg.to_dict(),
        "scene": meta.get("scene", {}),
        "source": {"path": str(Path(checkpoint).resolve()), "file_sha256": file_sha256(checkpoint),
                   "weights_sha256": meta.get("sha256")},
        "inputs": {**{k: ["B", *cfg.input_shape(k)] for k in cfg.inputs},
                   **{f"{n}_in": [1, "B", cfg.hidden] for n in names}},
        "outputs": {"action": ["B", 3], **{f"{n}_out": [1, "B", cfg.hidden] for n in names}},
        "check": {"images": len(images), "source": image_source, "max_abs_diff": diff},
        "torch": torch.__version__,
    }
    text = json.dumps(sidecar, indent=2) + "\n"
    atomic_write(sidecar_path(path), lambda f: f.write(text.encode()))
    return sidecar


def read_sidecar(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The sidecar of artifact ``path``, checked against the artifact's bytes."""
    side = sidecar_path(path)
    if not Path(path).is_file():
        raise ExportError(f"{path}: no such artifact")
    try:
        meta = json.loads(side.read_text())
    except FileNotFoundError:
        raise ExportError(f"{path}: no sidecar {side.name} (export with `orbit export`)") from None
    except json.JSONDecodeError as e:
        raise ExportError(f"{side}: not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != SIDECAR_FORMAT:
        raise ExportError(f"{side}: not an {SIDECAR_FORMAT} sidecar")
    if meta.get("artifact_sha256") != file_sha256(path):
        raise ExportError(f"{path}: does not match the sha256 in {side.name}")
    return meta


class ArtifactController:
    """An exported policy with the interface of :class:`PolicyController`."""

    def __init__(self, run: Runner, cfg: PolicyConfig, meta: dict[str, Any]) -> None:
        self._run = run
        self.cfg = cfg
        self.meta = meta
        self._state = zero_state(cfg)

    def reset(self) -> None:
        """Forget the recurrent state (new episode or broken image stream)."""
        self._state = zero_state(self.cfg)

    @property
    def inputs(self) -> tuple[str, ...]:
        """The observation keys ``act`` reads (the artifact's named inputs)."""
        return self.cfg.inputs

    def act(self, obs: Observation) -> np.ndarray:
        """The action (3,) in m/s, base_link, for one observation holding (at least) the
        declared inputs, fed to the artifact by name."""
        action, self._state = self._run(batch_of(self.cfg, obs), self._state)
        return action[0].astype(np.float64)


def load_artifact(path: str | os.PathLike[str], backend: str,
                  threads: int | None = None) -> ArtifactController:
    """Load an exported policy for ``backend`` ("torchscript" or "onnx"); ``threads`` sets the
    intra-op threads of its runtime (None: leave as is)."""
    if backend not in FORMATS:
        raise ExportError(f"backend must be one of {FORMATS}, got {backend!r}")
    meta = read_sidecar(path)
    if meta.get("artifact_format") != backend:
        raise ExportError(f"{path}: is a {meta.get('artifact_format')} artifact, "
                          f"not {backend}")
    try:
        cfg = PolicyConfig.from_dict(meta["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise ExportError(f"{path}: invalid policy config in the sidecar ({e})") from None
    try:
        run = _runner(Path(path), backend, cfg, threads)
    except ExportError:
        raise
    except Exception as e:  # the runtimes raise their own untyped errors on a corrupt file
        first = (str(e).strip().splitlines() or [""])[0][:200]
        raise ExportError(f"{path}: not a loadable {backend} artifact "
                          f"({type(e).__name__}: {first})") from None
    return ArtifactController(run, cfg, meta)
