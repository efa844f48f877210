"""The ``orbit`` command line: one console script, one subcommand per job."""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from orbit_cli import bag, errors, launch

if TYPE_CHECKING:
    from orbit_sim.rollout import Controller
    from orbit_sim.scene import SceneConfig
    from orbit_trainer.general import SuiteCurve


def _start(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--start takes x,y in metres, got {text!r}") from e
    return x, y


def _names(text: str) -> tuple[str, ...]:
    return tuple(n for n in text.split(",") if n)


def add_shot_arguments(p: argparse.ArgumentParser) -> None:
    """``--radius --altitude --speed --direction``: override the scene's [orbit] shot."""
    p.add_argument("--radius", type=float, help="signed orbit radius (m), PX4: > 0 clockwise")
    p.add_argument("--altitude", type=float, help="orbit altitude (m), inside the reward band")
    p.add_argument("--speed", type=float, help="tangential speed (m/s), v^2/|r| <= accel_max")
    p.add_argument("--direction", choices=["cw", "ccw"],
                   help="sets the sign of the radius (seen from above)")


def _shot_param(text: str) -> tuple[str, float]:
    name, _, value = text.partition("=")
    try:
        return name.strip(), float(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"--shot-param takes name=value, got {text!r}") from e


def add_shot_type_arguments(p: argparse.ArgumentParser) -> None:
    """``--shot TYPE --shot-param name=value``: the shot type and its further parameters
    (docs/shots.md: what radius, altitude and speed mean for each)."""
    p.add_argument("--shot", help="shot type: orbit, chase, flyby or another registered one "
                                  "(default: the scene's)")
    p.add_argument("--shot-param", type=_shot_param, action="append", metavar="NAME=VALUE",
                   help="a further parameter of the shot type (repeatable)")


def shot_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``with_shot`` keyword arguments given on the command line (the shot type and its
    parameters only when given)."""
    out = {k: getattr(args, k) for k in ("radius", "altitude", "speed", "direction")}
    if getattr(args, "shot", None) is not None:
        out["shot"] = args.shot
    if getattr(args, "shot_param", None) is not None:
        out["params"] = tuple(args.shot_param)
    return out


def train_inputs(args: argparse.Namespace) -> tuple[str, ...] | None:
    """``--inputs`` as keys, with ``shot_lag`` added by ``--shot-lag``; None if neither is
    given (the inputs then come from --config or PolicyConfig)."""
    from orbit_policy.config import PolicyConfig

    if args.inputs is None and not args.shot_lag:
        return None
    text = PolicyConfig.inputs if args.inputs is None else args.inputs.split(",")
    keys = [k.strip() for k in text if k.strip()]
    if args.shot_lag and "shot_lag" not in keys:
        keys.append("shot_lag")
    return tuple(keys)


def controller_name(args: argparse.Namespace) -> str:
    """``--controller``, else ``policy`` when a checkpoint is named, else ``mpc``."""
    return args.controller or ("policy" if args.checkpoint else "mpc")


def eval_controller(args: argparse.Namespace, name: str, scene: SceneConfig) -> Controller:
    """The controller ``orbit eval`` flies in ``scene``, behind the shield with ``--shield``."""
    from orbit_cli.evaluate import make_controller

    controller = make_controller(name, scene, args.checkpoint, args.backend)
    if args.shield:
        from orbit_sim.shielded import with_shield

        controller = with_shield(controller, scene)
    return controller


def cmd_eval(args: argparse.Namespace) -> int:
    from orbit_cli.evaluate import policy_shots, write_episode
    from orbit_sim.env import OrbitEnv
    from orbit_sim.rollout import run_episode
    from orbit_sim.scene import load_scene

    if args.suite:
        return cmd_eval_suite(args)
    scene = load_scene(args.scene).with_shot(**shot_overrides(args))
    if args.appearance is not None:
        scene = scene.with_appearance(args.appearance)
    if args.max_steps is not None:
        scene = dataclasses.replace(scene, max_steps=args.max_steps)
    name = controller_name(args)
    env = OrbitEnv(scene, shots=policy_shots(name, args.checkpoint, args.backend))
    controller = eval_controller(args, name, env.scene)
    with tqdm(total=env.scene.max_steps, desc=f"{name} {args.start}") as bar:
        result = run_episode(env, controller, args.start, seed=args.seed, progress=bar)
    write_episode(result, env, name, Path(args.out))
    env.close()
    print(json.dumps(result.metrics, indent=2))
    return 0


def cmd_eval_suite(args: argparse.Namespace) -> int:
    from orbit_cli.evaluate import policy_shots
    from orbit_cli.suite import SuiteConfig, run_suite, write_suite

    if any(v is not None for v in shot_overrides(args).values()):
        print("orbit eval: --suite flies each scene file's own shot; drop the shot overrides",
              file=sys.stderr)
        return 2
    name = controller_name(args)
    report = run_suite(Path(args.suite),
                       lambda scene: eval_controller(args, name, scene),
                       SuiteConfig(seed=args.seed, max_steps=args.max_steps,
                                   appearance=args.appearance,
                                   shots=policy_shots(name, args.checkpoint, args.backend)),
                       label=name)
    report["checkpoint"] = args.checkpoint
    table = write_suite(report, Path(args.out))
    print(table)
    print(json.dumps(report))
    return 0


def cmd_scenes(args: argparse.Namespace) -> int:
    from orbit_sim.dev_suite import write_dev_suite
    from orbit_sim.generator import generate_scene
    from orbit_sim.scene import scene_to_toml

    if args.action == "suite":
        print(json.dumps({"wrote": [str(p) for p in write_dev_suite(Path(args.out))]}))
        return 0
    if args.action == "visual-suite":
        from orbit_sim.visual_suite import visual_suite

        paths = write_dev_suite(Path(args.out), visual_suite(),
                                "`orbit scenes visual-suite` (orbit_sim/visual_suite.py)")
        print(json.dumps({"wrote": [str(p) for p in paths]}))
        return 0
    if args.action == "shot-suites":
        from orbit_sim.shot_suite import write_shot_suites

        print(json.dumps({"wrote": [str(p) for p in write_shot_suites(Path(args.out))]}))
        return 0
    if args.seed is None:
        print("orbit scenes generate: --seed is required", file=sys.stderr)
        return 2
    gen = None
    if args.config:
        from orbit_trainer.config import build_configs, load_config_file

        gen = build_configs(load_config_file(args.config), {})["train"].generator
    scene = generate_scene(args.seed, gen)
    text = scene_to_toml(scene, f"generate_scene(seed={args.seed}): orbit scenes generate "
                                f"--seed {args.seed}"
                                + (f" --config {args.config}" if args.config else ""))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(json.dumps({"out": args.out, "boxes": len(scene.boxes), "starts": len(scene.starts),
                      "orbit": dataclasses.asdict(scene.orbit)}))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from orbit_cli.demo import run_demo
    from orbit_policy.controller import DEFAULT_CHECKPOINT

    return run_demo(Path(args.out), args.scene,
                    Path(args.checkpoint) if args.checkpoint else DEFAULT_CHECKPOINT)


def train_flags(args: argparse.Namespace) -> dict[str, dict[str, object]]:
    """Section -> field -> value of the config fields given on the ``orbit train`` command
    line: an option left out is None (its value comes from --config or the dataclass)."""
    from orbit_trainer.config import config_sections

    flags = {section: {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
                       if getattr(args, f.name, None) is not None}
             for section, cls in config_sections().items()}
    if args.baseline:
        flags["ddpg"]["distill_lambda"] = 0.0
    inputs = train_inputs(args)
    if inputs is not None:
        flags["policy"]["inputs"] = inputs
    if args.random_appearance:
        flags["train"]["generator"] = {"appearance": True}
    return flags


def cmd_train(args: argparse.Namespace) -> int:
    from orbit_trainer.config import ConfigError, ScaleConfig, build_configs, load_config_file
    from orbit_trainer.loop import make_trainer

    try:
        configs = build_configs(load_config_file(args.config) if args.config else {},
                                train_flags(args))
        scale = ScaleConfig(actors=args.actors, ray_address=args.ray_address,
                            device=args.device, broadcast_every=args.broadcast_every)
    except ValueError as exc:
        raise ConfigError(f"orbit train: {exc}") from None
    trainer = make_trainer(configs["train"], configs["ddpg"], configs["policy"], scale)
    if args.from_bag:
        code = bag.prefill_trainer(trainer, args.from_bag,
                                   require_mpc=not configs["ddpg"].baseline)
        if code:
            return code
    result = trainer.train(progress=not args.no_progress, on_episode=suite_curve(args))
    print(json.dumps({k: v for k, v in result.items() if k != "last_eval"}))
    return 0


def suite_curve(args: argparse.Namespace) -> SuiteCurve | None:
    """``orbit train --suite-every K``: the dev-suite curve callback (None when off)."""
    if not args.suite_every:
        return None
    from orbit_trainer.general import SuiteCurve, SuiteCurveConfig

    return SuiteCurve(SuiteCurveConfig(suite=args.suite, every=args.suite_every,
                                       cache=args.suite_cache, seed=args.suite_seed,
                                       max_steps=args.suite_max_steps))


def ddpg_options(args: argparse.Namespace, cls: type) -> dict[str, object]:
    """``orbit experiment``'s DDPG options, each the experiment's default unless given."""
    names = ("distill_lambda", "learning_starts", "normalise_q", "ou_sigma")
    return {n: getattr(cls, n) if getattr(args, n) is None else getattr(args, n) for n in names}


def cmd_experiment_general(args: argparse.Namespace) -> int:
    from orbit_trainer.general import GeneralConfig, run

    cfg = GeneralConfig(seeds=tuple(args.seeds), episodes=args.episodes,
                        image_only_episodes=args.image_only_episodes, scene=args.scene,
                        suite=args.suite, suite_every=args.suite_every,
                        runs=args.runs or GeneralConfig.runs, out=args.out or GeneralConfig.out,
                        jobs=args.jobs, install=args.install_default,
                        train_config=args.train_config,
                        **ddpg_options(args, GeneralConfig))
    result = run(cfg, train=not args.report_only)
    print(json.dumps({"runs": {r["run"]: {k: r[k] for k in ("episodes", "ratio_to_mpc",
                                                            "min_scene_ratio", "all_targets")}
                               for r in result["runs"]},
                      "installed": result["installed"], "out": cfg.out}))
    return 0


def cmd_experiment_shots(args: argparse.Namespace) -> int:
    from orbit_trainer.config import ConfigError
    from orbit_trainer.general import GeneralConfig
    from orbit_trainer.shots import ShotsConfig, run

    try:
        cfg = ShotsConfig(seeds=tuple(args.seeds), episodes=args.episodes,
                          per_shot=args.per_shot, shots=tuple(args.shots or ()),
                          scenes=args.scenes, train_config=args.train_config,
                          runs=args.runs or ShotsConfig.runs, out=args.out or ShotsConfig.out,
                          jobs=args.jobs,
                          settings=GeneralConfig(**ddpg_options(args, GeneralConfig)))
    except ValueError as exc:
        raise ConfigError(f"orbit experiment shots: {exc}") from None
    result = run(cfg, train=not args.report_only)
    print(json.dumps({"runs": {r["run"]: r["targets"] for r in result["runs"]},
                      "out": cfg.out}))
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from orbit_trainer.config import ExperimentConfig
    from orbit_trainer.experiment import report, run_trainings

    if args.name == "general":
        return cmd_experiment_general(args)
    if args.name == "shots":
        return cmd_experiment_shots(args)
    cfg = ExperimentConfig(scene=args.scene, seeds=tuple(args.seeds),
                           distilled_episodes=args.distilled_episodes,
                           baseline_episodes=args.baseline_episodes,
                           smooth_episodes=args.smooth_episodes, lag_episodes=args.lag_episodes,
                           lag_distill_lambda=args.lag_distill_lambda,
                           lag_updates_per_step=args.lag_updates_per_step,
                           lag_ou_sigma=args.lag_ou_sigma,
                           runs=args.runs or ExperimentConfig.runs,
                           out=args.out or ExperimentConfig.out,
                           jobs=args.jobs, **ddpg_options(args, ExperimentConfig),
                           install_default=args.install_default)
    walls = {} if args.report_only else run_trainings(cfg)
    result = report(cfg, walls)
    print(json.dumps({"table_i": {k: {st: v[st]["mean_reward"] for st in v}
                                  for k, v in result["summary"].items()},
                      "out": cfg.out}))
    return 0


def cmd_imitate(args: argparse.Namespace) -> int:
    import torch

    from orbit_trainer.imitation import ImitationConfig, imitate, oracle, probe

    if args.probe and args.oracle:
        print("orbit imitate: --probe and --oracle are two different reports: pick one",
              file=sys.stderr)
        return 2
    if (args.probe or args.oracle) and (args.trunk or args.recurrent):
        print("orbit imitate: --trunk/--recurrent choose the fitted actor; --probe and "
              "--oracle fit heads only", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    cfg = ImitationConfig(run=args.run, updates=args.updates, batch_size=args.batch_size,
                          episodes_per_batch=args.episodes_per_batch, lr=args.lr,
                          holdout=args.holdout, trunk=args.trunk, recurrent=args.recurrent,
                          eval_every=args.eval_every, seed=args.seed, scene=args.scene,
                          out=args.out, oracle_episodes=args.oracle_episodes)
    if args.probe or args.oracle:
        report = (probe if args.probe else oracle)(cfg, progress=not args.no_progress)
        print(json.dumps({"zero_action_loss": report["zero_action_loss"]}
                         | {k: v["best_heldout_loss"] for k, v in report["inputs"].items()}))
        return 0
    report = imitate(cfg, progress=not args.no_progress)
    print(json.dumps({k: report[k] for k in ("zero_action_loss", "run_policy_heldout_loss",
                                             "final_heldout_loss")}
                     | {name: e["mean_reward"] for name, e in report["eval"].items()}))
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from orbit_sim.calibrate import calibrate
    from orbit_sim.scene import calibration_path, load_scene, scene_path

    path = scene_path(args.scene)
    _, report = calibrate(load_scene(path, calibrated=False), path, n=args.samples, seed=args.seed)
    print(f"wrote {calibration_path(path)}")
    print(json.dumps(report))
    return 0


BENCHES = ("sim", "mpc", "train", "graph", "policy", "bag", "reset", "failsafe", "scale")


def run_bench(what: str, scene: str, steps: int | None) -> dict:
    """One benchmark's result dict."""
    if what == "sim":
        from orbit_sim.bench import bench_sim

        return bench_sim(scene, steps=steps or 1000)
    if what == "reset":
        from orbit_sim.bench import bench_reset

        return bench_reset(scene, resets=steps or 50)
    if what == "mpc":
        from orbit_cli.bench_mpc import bench_mpc_scene

        return bench_mpc_scene(scene, steps=steps or 300)
    if what == "bag":
        from orbit_cli.bench_bag import bench_bag

        return bench_bag(steps=steps or 300)
    if what == "train":
        from orbit_cli.bench_train import bench_train

        return bench_train(steps=steps or 300)
    if what == "policy":
        from orbit_cli.bench_policy import bench_policy

        return bench_policy(steps=steps or 2000)
    if what == "scale":
        from orbit_cli.bench_scale import bench_scale

        return bench_scale(steps=steps or 300, scene=scene)
    if what == "failsafe":
        from orbit_cli.bench_failsafe import bench_failsafe

        return bench_failsafe(scene, trials=steps or 5)
    from orbit_cli.bench_graph import bench_graph

    return bench_graph(scene, steps=steps or 1000)


def cmd_bench(args: argparse.Namespace) -> int:
    import platform
    import time

    results: dict = {}
    if args.out and Path(args.out).exists():
        results = json.loads(Path(args.out).read_text())
    for what in BENCHES if args.what == "all" else (args.what,):
        run = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "machine": f"{platform.platform()}, {os.cpu_count()} CPUs",
               "load_average_1min_before": os.getloadavg()[0]}
        t0 = time.perf_counter()
        run.update(run_bench(what, args.scene, args.steps if args.what != "all" else None))
        run["bench_wall_s"] = time.perf_counter() - t0
        results[what] = run
        if args.what == "all":
            print(f"{what}: {json.dumps(run)}", flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results if args.what == "all" else results[args.what]))
    return 0


def cmd_launch(args: argparse.Namespace) -> int:
    return launch.run(args)


def cmd_bag(args: argparse.Namespace) -> int:
    return bag.run(args)


def cmd_export(args: argparse.Namespace) -> int:
    from orbit_cli import export

    return export.run(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    from orbit_policy.controller import BACKENDS
    from orbit_policy.observation import OBSERVATION
    from orbit_sim.appearance import PRESETS

    p = argparse.ArgumentParser(prog="orbit", description=__doc__)
    p.add_argument("-v", "--verbose", action="store_true",
                   help="debug logging, and a traceback with every error")
    sub = p.add_subparsers(dest="command", required=True)

    e = sub.add_parser("eval", help="fly one episode with a controller and measure it")
    e.add_argument("--controller", choices=["mpc", "policy"],
                   help="default: policy with --checkpoint, else mpc")
    e.add_argument("--checkpoint", help="policy checkpoint (default: the committed one), or "
                   "with --backend onnx/torchscript an artifact of `orbit export`")
    e.add_argument("--backend", choices=BACKENDS, default="torch",
                   help="inference runtime of --controller policy")
    e.add_argument("--scene", default="paper")
    e.add_argument("--start", type=_start, default=(0.0, 0.0), help="x,y in metres")
    e.add_argument("--seed", type=int, default=0,
                   help="reset seed (with --suite: of each scene's first episode)")
    e.add_argument("--out", default="out/eval")
    add_shot_arguments(e)
    add_shot_type_arguments(e)
    e.add_argument("--suite", metavar="DIR",
                   help="every start of every scene file in DIR, and the MPC on the same "
                        "episodes; writes suite.json and suite.md to --out")
    e.add_argument("--max-steps", type=int,
                   help="override the scene's max_steps (with --suite: every scene's)")
    e.add_argument("--shield", action="store_true",
                   help="fly behind the onboard LiDAR collision shield (docs/safety.md); with "
                        "--suite the controller flies behind it, the MPC does not")
    e.add_argument("--appearance", choices=list(PRESETS),
                   help="fly under a named appearance condition (with --suite: every scene)")
    e.set_defaults(func=cmd_eval)

    d = sub.add_parser("demo", help="the main job: the committed policy flies the Orbit "
                                    "through the node graph from [0, 0], the MPC beside it")
    d.add_argument("--scene", default="paper")
    d.add_argument("--out", default="out/demo")
    d.add_argument("--checkpoint", default="",
                   help="policy file to fly (default: the committed image-only policy; "
                        "orbit_policy/checkpoints/shot_lag.safetensors takes the shot lag)")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("train", help="MPC-distilled DDPG in-process (Algorithm 1)",
                       epilog="Every option left out takes its value from --config, else the "
                              "default of TrainConfig, DDPGConfig or PolicyConfig "
                              "(orbit_trainer/config.py, orbit_policy/config.py); a run's "
                              "config.json lists them all. --actors, --ray-address, "
                              "--broadcast-every and --device (ScaleConfig: how the run is "
                              "spread, docs/scale.md) are not part of it.")
    t.add_argument("--scene")
    t.add_argument("--scenes", choices=["fixed", "random"],
                   help="random: a generated scene per episode (evaluation stays on --scene)")
    t.add_argument("--random-appearance", action="store_true", default=None,
                   help="a random look per episode: of each generated scene, or of the "
                        "fixed --scene (docs/visual.md)")
    add_shot_arguments(t)
    t.add_argument("--shot", help="shot type of the training episodes (orbit_sim.shots), or "
                                  "mix: each episode draws one, with its example command "
                                  "(with --scenes random: a command drawn for the scene)")
    t.add_argument("--teacher-margin", type=float,
                   help="extra clearance (m) the training teacher keeps from the obstacles")
    t.add_argument("--episodes", type=int)
    t.add_argument("--seed", type=int)
    t.add_argument("--out", help="run directory (resumed if present)")
    t.add_argument("--baseline", action="store_true", help="plain DDPG: distill_lambda = 0")
    t.add_argument("--distill-lambda", type=float,
                   help="λ of eq. 7")
    t.add_argument("--q-filter", action="store_true", default=None,
                   help="distil only where Q prefers a_MPC")
    t.add_argument("--augment", type=_names,
                   help="augment the actor's and critic's minibatch images: comma-separated "
                        "shift,blur,color,noise (DrQ)")
    t.add_argument("--normalise-q", action="store_true", default=None,
                   help="divide the -Q term of eq. 7 by mean |Q| (TD3+BC)")
    t.add_argument("--recurrent", choices=["none", "gru", "lstm"])
    t.add_argument("--trunk", choices=["small", "nature"])
    t.add_argument("--inputs", help="observation keys of the policy, comma-separated, of "
                                    f"{','.join(OBSERVATION)} (default: image only)")
    t.add_argument("--shot-lag", action="store_true", default=None,
                   help="alias: add shot_lag to the inputs (the onboard shot-lag estimate)")
    t.add_argument("--sigma-smooth", type=float,
                   help="override σ_smooth of eq. 14 (the smooth run uses 0.2)")
    t.add_argument("--jitter", type=float,
                   help="override the box-position jitter of training resets (m)")
    t.add_argument("--learning-starts", type=int)
    t.add_argument("--ou-sigma", type=float,
                   help="Ornstein-Uhlenbeck noise scale (normalised action units)")
    t.add_argument("--grad-clip", type=float,
                   help="max gradient norm per network (default: no clipping)")
    t.add_argument("--buffer-size", type=int)
    t.add_argument("--batch-size", type=int,
                   help="minibatch size (sequences with --recurrent)")
    t.add_argument("--train-every", type=int,
                   help="environment steps per round of updates")
    t.add_argument("--updates-per-step", type=int,
                   help="minibatch updates per round")
    t.add_argument("--seq-len", type=int,
                   help="with --recurrent: trained steps per sampled sequence")
    t.add_argument("--burn-in", type=int,
                   help="with --recurrent: warm-up steps before them (at most back to the "
                        "episode start; >= max_steps gives the whole history)")
    t.add_argument("--from-start", action="store_true", default=None,
                   help="with --recurrent: train the first --seq-len steps of an episode, "
                        "from its start, without burn-in (--seq-len >= max_steps: the whole "
                        "history)")
    t.add_argument("--eval-every", type=int)
    t.add_argument("--checkpoint-every", type=int)
    t.add_argument("--torch-threads", type=int)
    t.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")
    from orbit_trainer.general import GeneralConfig, SuiteCurveConfig
    from orbit_trainer.shots import ShotsConfig

    t.add_argument("--suite-every", type=int, default=SuiteCurveConfig.every, metavar="K",
                   help="fly the dev suite with the current actor every K episodes (and "
                        "after the last) into suite_eval.csv; 0 (default) = off")
    t.add_argument("--suite", default=SuiteCurveConfig.suite, help="with --suite-every: the "
                   "suite folder")
    t.add_argument("--suite-cache", default=SuiteCurveConfig.cache, metavar="FILE",
                   help="with --suite-every: the MPC's cached suite episodes (default: "
                        "suite_mpc.json in --out)")
    t.add_argument("--suite-seed", type=int, default=SuiteCurveConfig.seed,
                   help="with --suite-every: reset seed of each scene's first episode")
    t.add_argument("--suite-max-steps", type=int, default=SuiteCurveConfig.max_steps,
                   help="with --suite-every: override every suite scene's max_steps")
    t.add_argument("--config", metavar="FILE",
                   help="JSON or YAML shaped like a run's config.json ({train: {...}, ddpg: "
                        "{...}, policy: {...}}); the options given here override it")
    from orbit_trainer.config import DEVICES, ScaleConfig

    t.add_argument("--actors", type=int, default=ScaleConfig.actors, metavar="N",
                   help="collect with N rollout actors on Ray (pip install '.[scale]'); 0 "
                        "(default): the single process, without Ray")
    t.add_argument("--ray-address", default=ScaleConfig.ray_address, metavar="ADDR",
                   help="with --actors: join this Ray cluster (default: a local instance)")
    t.add_argument("--broadcast-every", type=int, default=ScaleConfig.broadcast_every,
                   metavar="K", help="with --actors: learner updates between two weight "
                                     "broadcasts to the actors")
    t.add_argument("--device", choices=DEVICES, default=ScaleConfig.device,
                   help="device of the learner (nets, minibatches, updates); actors act on "
                        "the CPU")
    t.add_argument("--from-bag", nargs="+", default=[], metavar="PATH",
                   help="pre-fill the replay buffer from recorded runs (rosbag2 directories "
                        "or .mcap files; fresh runs only)")
    t.set_defaults(func=cmd_train)

    from orbit_trainer.config import ExperimentConfig

    x = sub.add_parser("experiment", help="the paper's experiments (paper), the general "
                       "policy on the dev suite (general) or the shot policies on the shot "
                       "suites (shots), over seeds")
    x.add_argument("name", choices=["paper", "general", "shots"])
    x.add_argument("--scene", default=ExperimentConfig.scene)
    x.add_argument("--seeds", type=int, nargs="+", default=list(ExperimentConfig.seeds))
    x.add_argument("--distilled-episodes", type=int, default=ExperimentConfig.distilled_episodes)
    x.add_argument("--baseline-episodes", type=int, default=ExperimentConfig.baseline_episodes)
    x.add_argument("--smooth-episodes", type=int, default=ExperimentConfig.smooth_episodes)
    x.add_argument("--lag-episodes", type=int, default=ExperimentConfig.lag_episodes,
                   help="distilled runs with the shot-lag input (0 skips them)")
    x.add_argument("--lag-distill-lambda", type=float,
                   default=ExperimentConfig.lag_distill_lambda, help="λ of the shot-lag runs")
    x.add_argument("--lag-updates-per-step", type=int,
                   default=ExperimentConfig.lag_updates_per_step,
                   help="minibatch updates per step of the shot-lag runs")
    x.add_argument("--lag-ou-sigma", type=float, default=ExperimentConfig.lag_ou_sigma,
                   help="exploration noise of the shot-lag runs")
    x.add_argument("--runs", help=f"default: {ExperimentConfig.runs} (paper), "
                                  f"{GeneralConfig.runs} (general)")
    x.add_argument("--out", help=f"default: {ExperimentConfig.out} (paper), "
                                 f"{GeneralConfig.out} (general)")
    x.add_argument("--episodes", type=int, default=GeneralConfig.episodes,
                   help="general: episode budget per seed")
    x.add_argument("--image-only-episodes", type=int, default=GeneralConfig.image_only_episodes,
                   help="general: budget of the image-only runs, one per seed (0 skips them)")
    x.add_argument("--suite", default=GeneralConfig.suite, help="general: the dev suite")
    x.add_argument("--suite-every", type=int, default=GeneralConfig.suite_every,
                   help="general: dev-suite evaluation period of the runs (episodes)")
    x.add_argument("--train-config",
                   help="general, shots: an orbit train --config file every run also takes "
                        "(e.g. results/general/blocking.yaml, another scene distribution)")
    x.add_argument("--per-shot", action="store_true",
                   help="shots: one policy per shot and seed instead of one for all shots")
    x.add_argument("--shots", nargs="+", metavar="SHOT",
                   help="shots, with --per-shot: only these shots' runs (default: every shot)")
    x.add_argument("--scenes", choices=["fixed", "random"], default=ShotsConfig.scenes,
                   help="shots: random trains on the generated distribution (docs/shots.md; "
                        "give it its own --runs and --out)")
    x.add_argument("--jobs", type=int, default=ExperimentConfig.jobs)
    x.add_argument("--distill-lambda", type=float,
                   help=f"λ of eq. 7 for the distilled runs (paper: "
                        f"{ExperimentConfig.distill_lambda:g}, general: "
                        f"{GeneralConfig.distill_lambda:g})")
    x.add_argument("--learning-starts", type=int,
                   help=f"environment steps before the first update, in every run (paper: "
                        f"{ExperimentConfig.learning_starts}, general: "
                        f"{GeneralConfig.learning_starts})")
    x.add_argument("--normalise-q", action=argparse.BooleanOptionalAction,
                   help=f"TD3+BC normalisation of -Q in the distilled and smooth runs (paper: "
                        f"{ExperimentConfig.normalise_q}, general: {GeneralConfig.normalise_q})")
    x.add_argument("--ou-sigma", type=float,
                   help=f"exploration noise of the distilled and smooth runs (the baseline "
                        f"keeps 0.2; paper: {ExperimentConfig.ou_sigma:g}, general: "
                        f"{GeneralConfig.ou_sigma:g})")
    x.add_argument("--install-default", action=argparse.BooleanOptionalAction,
                   default=ExperimentConfig.install_default,
                   help="paper: copy the best distilled (and shot-lag) seed's checkpoint "
                        "over the committed default (and shot_lag) policy; general: the best "
                        "seed to general.safetensors, only if it meets every target (default: "
                        "off)")
    x.add_argument("--report-only", action="store_true",
                   help="rebuild the report from the run directories, train nothing")
    x.set_defaults(func=cmd_experiment)

    from orbit_trainer.imitation import ImitationConfig

    im = sub.add_parser("imitate", help="fit an actor to the MPC on a run's buffer (the "
                        "distillation term alone) and evaluate it")
    im.add_argument("run", help="training run directory (buffer.npz, last.safetensors)")
    im.add_argument("--updates", type=int, default=ImitationConfig.updates)
    im.add_argument("--batch-size", type=int, default=ImitationConfig.batch_size)
    im.add_argument("--episodes-per-batch", type=int,
                    default=ImitationConfig.episodes_per_batch, help="recurrent actors")
    im.add_argument("--lr", type=float, default=ImitationConfig.lr)
    im.add_argument("--holdout", type=float, default=ImitationConfig.holdout,
                    help="share of the episodes held out")
    im.add_argument("--trunk", choices=["small", "nature"], default=ImitationConfig.trunk,
                    help="default: the run's")
    im.add_argument("--recurrent", choices=["none", "gru", "lstm"],
                    default=ImitationConfig.recurrent, help="default: the run's")
    im.add_argument("--eval-every", type=int, default=ImitationConfig.eval_every,
                    help="updates between held-out evaluations")
    im.add_argument("--seed", type=int, default=ImitationConfig.seed)
    im.add_argument("--scene", default=ImitationConfig.scene)
    im.add_argument("--out", default=ImitationConfig.out)
    im.add_argument("--probe", action="store_true",
                    help="instead: fit heads on the run actor's frozen image features, with "
                    "and without the previous action and the step index (probe.json)")
    im.add_argument("--oracle", action="store_true",
                    help="instead: fly the run's actor as in training, label its states by "
                    "the MPC and fit heads on ground-truth state features (oracle.json)")
    im.add_argument("--oracle-episodes", type=int, default=ImitationConfig.oracle_episodes)
    im.add_argument("--no-progress", action="store_true")
    im.set_defaults(func=cmd_imitate)

    c = sub.add_parser("calibrate", help="fit p(d) of the occlusion reward for a scene")
    c.add_argument("--scene", default="paper")
    c.add_argument("--samples", type=int, default=600)
    c.add_argument("--seed", type=int, default=0)
    c.set_defaults(func=cmd_calibrate)

    sc = sub.add_parser("scenes", help="write a generated scene file, or the dev suite's files")
    sc.add_argument("action", choices=["generate", "suite", "visual-suite", "shot-suites"])
    sc.add_argument("--seed", type=int, help="generate: the generator's seed")
    sc.add_argument("--config", help="generate: draw from the distribution of this orbit train "
                                     "--config file (its train.generator)")
    sc.add_argument("--out", required=True,
                    help="generate: scene file to write (.toml); suite, visual-suite: its folder; "
                         "shot-suites: the folder of one folder per shot")
    sc.set_defaults(func=cmd_scenes)

    la = sub.add_parser("launch", help="start a node graph from a profile (one process per node)")
    launch.add_arguments(la)
    la.set_defaults(func=cmd_launch)

    bg = sub.add_parser("bag", help="record, play, inspect and salvage rosbag2 recordings")
    bag.add_arguments(bg)
    bg.set_defaults(func=cmd_bag)

    from orbit_cli import export, shot

    sh = sub.add_parser("shot", help="command the shot of a running graph (latched /orbit/shot)")
    add_shot_arguments(sh)
    add_shot_type_arguments(sh)
    shot.add_arguments(sh)
    sh.set_defaults(func=shot.run)

    ex = sub.add_parser("export", help="write the policy as TorchScript or ONNX for onboard use")
    export.add_arguments(ex)
    ex.set_defaults(func=cmd_export)

    b = sub.add_parser("bench", help="benchmarks; each prints one JSON object last")
    b.add_argument("what", choices=[*BENCHES, "all"])
    b.add_argument("--scene", default="paper")
    b.add_argument("--steps", type=int, default=None)
    b.add_argument("--out", help="also write the results into this JSON file, replacing the "
                   "entries of the benches run and keeping the others")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``orbit`` console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except Exception as exc:
        if args.verbose or not isinstance(exc, errors.user_errors()):
            raise
        print(errors.error_line(exc), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
