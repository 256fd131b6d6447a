"""The ``roscom`` command: train, evaluate, plot, demo, verify, codegen.

    roscom train --env circle --algo roscom-ppo --seed 0 [--total-steps N] [--epochs E] [--run-dir DIR]
                 [--eta 0.99] [--risk cvar|var|cantelli|exact] [--noise known|online] [--mode nullspace|qp]
                 [--discretisation discrete|euler]
                 [--eval-episodes K] [--config FILE] [--tensorboard] [--overwrite] [--no-progress]
    roscom train --resume RUN_DIR [--no-progress]
    roscom evaluate RUN_DIR [--episodes N] [--seed S] [--video FILE.gif|FILE.mp4] [--video-episodes K]
    roscom plot RUN_DIR [RUN_DIR ...] [--out PNG] [--x epoch|env_steps]
    roscom plot SWEEP_DIR [--out DIR]          (a folder with sweep.json: comparisons and bound figures)
    roscom sweep CONFIG [CONFIG ...] [--out SWEEP_DIR] [--workers N] [--backend local|ray] [--address auto]
                 [--dry-run] [--no-plot] [--export DIR]
    roscom demo [--total-steps N] [--run-dir runs/demo] [--seed S]
    roscom verify [--env circle | --constraints FILE.py] [--method roscom|atacom] [--risk cvar] [--eta 0.99]
                  [--steps N] [--mode nullspace|qp] [--discretisation discrete|euler] [--k-c K]
                  [--policy random|smooth|boundary|RUN_DIR] [--noise-law gaussian|student_t3|uniform|bimodal]
                  [--lag RATE[,RATE...]] [--delay STEPS] [--nominal-tol 1e-6] [--out DIR]
    roscom codegen FILE.py [--out DIR] [--name NAME] [--example FUNCTION]
    roscom codegen FILE.py --controller DIR [--name NAME]   (a C controller: docs/c_api.md)

Usage errors (an unknown env or algo, a bad value) exit with code 2, a missing or
already used run folder or a checkpoint that cannot be resumed with 1, an interrupt
with 130 (Ctrl-C) or 143 (SIGTERM).
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
from pathlib import Path

from .discrete import DISCRETISATIONS
from .errors import CheckpointError, CodegenError, InvalidParameterError, MissingDependencyError, UnsafePathError
from .experiments.config import LAYER_MODES, NOISE_MODES, RISKS, TrainConfig, read_config_file
from .experiments.demo import DEMO_TOTAL_STEPS
from .experiments.registry import ALGORITHMS, ENVIRONMENTS
from .experiments.training import TrainingInterrupted
from .verify import NOMINAL_TOLERANCE


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="roscom", description="Safe RL on stochastic constraint manifolds (ROSCOM).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    t = sub.add_parser("train", help="train an agent and write a run folder",
                       description="Train an agent with the paper's hyper-parameters (Table I circle, Table II "
                                   "air hockey); CLI options override a --config file, which overrides the tables.")
    t.add_argument("--env", choices=sorted(ENVIRONMENTS), default=None, help="task (default circle)")
    t.add_argument("--algo", choices=sorted(ALGORITHMS), default=None, help="algorithm (default roscom-ppo)")
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--total-steps", type=int, default=None, help="env steps (default epochs * horizon)")
    t.add_argument("--epochs", type=int, default=None, help="PPO rollouts of n_steps each")
    t.add_argument("--n-steps", type=int, default=None, help="horizon: env steps per rollout")
    t.add_argument("--run-dir", type=Path, default=None, help="default runs/<env>/<algo>/seed<k>")
    t.add_argument("--eta", type=float, default=None, help="safety probability (default 0.99)")
    t.add_argument("--risk", choices=RISKS, default=None, help="tightening of the noisy constraints (ROSCOM)")
    t.add_argument("--noise", choices=NOISE_MODES, default=None, help="declared noise or online estimate (ROSCOM)")
    t.add_argument("--mode", choices=LAYER_MODES, default=None, help="safety layer: null-space map or QP")
    t.add_argument("--discretisation", choices=DISCRETISATIONS, default=None,
                   help="safety layer map: discrete (the default) or euler (the paper's, to reproduce it)")
    t.add_argument("--eval-episodes", type=int, default=None, help="episodes of the final evaluation")
    t.add_argument("--config", type=Path, default=None, help="a .json/.toml/.yaml config (TrainConfig keys)")
    t.add_argument("--tensorboard", action="store_true", default=None,
                   help="also log to RUN_DIR/tensorboard/ (pip install 'roscom-opt[tensorboard]')")
    t.add_argument("--overwrite", action="store_true", help="replace the files of an existing run folder")
    t.add_argument("--no-progress", action="store_true", help="no progress bar (per-epoch lines only)")
    t.add_argument("--resume", type=Path, default=None, metavar="RUN_DIR",
                   help="continue the interrupted run of RUN_DIR from its last checkpoint, with its config.json "
                        "(loading the checkpoint executes code: resume only run folders you trust)")

    e = sub.add_parser("evaluate", help="evaluate a trained run and write evaluation.json")
    e.add_argument("run_dir", type=Path)
    e.add_argument("--episodes", type=int, default=None, help="default: the run's eval_episodes")
    e.add_argument("--seed", type=int, default=None, help="default: the run's evaluation seed")
    e.add_argument("--video", type=Path, default=None, metavar="FILE",
                   help="also render the first evaluation episode(s) to a .gif, or an .mp4 (the video extra)")
    e.add_argument("--video-episodes", type=int, default=1, help="episodes in the video (default 1)")

    p = sub.add_parser("plot", help="draw J and c_avg learning curves of one or several runs, or of a sweep",
                       description="Learning curves of run folders; given one sweep folder (with sweep.json), "
                                   "one figure per comparison of its config (mean and 95% Student-t band over "
                                   "seeds) and the safety-bound figures, into SWEEP_DIR/plots/.")
    p.add_argument("run_dirs", type=Path, nargs="+", metavar="RUN_DIR")
    p.add_argument("--out", type=Path, default=None, help="PNG path (default learning_curves.png, or "
                                                            "RUN_DIR/learning_curve.png for a single run); "
                                                            "for a sweep: the folder (default SWEEP_DIR/plots)")
    p.add_argument("--x", choices=("epoch", "env_steps"), default="epoch")

    w = sub.add_parser("sweep", help="train a grid of algorithms x tasks x seeds from a sweep config",
                       description="Train every run of the grid of CONFIG (.toml/.yaml/.json: algorithms, tasks, "
                                   "seeds, [train] overrides, comparisons) into SWEEP_DIR/<env>/<algo>/seed<k>/. "
                                   "Several configs merge into one grid (shared runs train once). A restarted "
                                   "sweep skips completed runs and resumes the others from their checkpoints; "
                                   "SWEEP_DIR/sweep.json lists the grid and each run's status.")
    w.add_argument("configs", type=Path, nargs="+", metavar="CONFIG")
    w.add_argument("--out", type=Path, default=None, metavar="SWEEP_DIR",
                   help="sweep folder (default: the config's sweep_dir, else runs/sweeps/<name>)")
    w.add_argument("--workers", type=int, default=None, help="parallel runs (default os.cpu_count())")
    w.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool, or Ray tasks (pip install 'roscom-opt[distributed]')")
    w.add_argument("--address", default=None, help="Ray cluster to join, e.g. auto after `ray start --head` "
                                                   "(default: start a local Ray with --workers CPUs)")
    w.add_argument("--dry-run", action="store_true", help="print the grid and what would run, train nothing")
    w.add_argument("--no-plot", action="store_true", help="do not draw SWEEP_DIR/plots when the sweep ends")
    w.add_argument("--export", type=Path, default=None, metavar="DIR",
                   help="copy the small outputs (each run's metrics.csv, summary.json, config.json, as the run "
                        "completes; sweep.json; at the end plots/) to DIR, e.g. results/<name>")
    w.add_argument("--allow-dirty", action="store_true",
                   help="start even though the checkout has uncommitted code or config changes, or its code is "
                        "not the installed package (the runs cannot name their commit: exploratory)")

    d = sub.add_parser("demo", help="train ROSCOM-PPO and ATACOM-PPO on the circle and compare them")
    d.add_argument("--total-steps", type=int, default=DEMO_TOTAL_STEPS,
                   help=f"env steps per algorithm (default {DEMO_TOTAL_STEPS})")
    d.add_argument("--run-dir", type=Path, default=Path("runs/demo"))
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--no-progress", action="store_true")

    v = sub.add_parser("verify", help="count true-constraint violations behind a layer; Clopper-Pearson bounds",
                       description="Run a task behind a safety layer for N steps and report, per constraint, the "
                                   "violation rate of the true sampled constraint with a 95% Clopper-Pearson upper "
                                   "bound, beside the promised 1 - eta. Writes verification.json and .png. "
                                   "A built-in task (--env), or your own system (--constraints FILE.py: the file "
                                   "`roscom codegen` takes; see roscom_opt/system_file.py).")
    target = v.add_mutually_exclusive_group()
    target.add_argument("--env", choices=sorted(ENVIRONMENTS), default=None, help="a built-in task (default circle)")
    target.add_argument("--constraints", type=Path, default=None, metavar="FILE.py",
                        help="a system file defining `constraints` or `manifold`, `q0`, and optionally dq0, x0, "
                             "dx0, p0, layer_options and plant(q, dq, u, dt, rng); it is executed")
    v.add_argument("--method", choices=("roscom", "atacom"), default="roscom",
                   help="roscom (tightened, fed the nominal parameters) or atacom (untightened: risk none, fed the "
                        "measured parameters)")
    v.add_argument("--risk", choices=RISKS, default=None, help="ROSCOM's tightening (default cvar)")
    v.add_argument("--eta", type=float, default=None, help="safety probability (default 0.99)")
    v.add_argument("--noise", choices=NOISE_MODES, default=None,
                   help="ROSCOM on a built-in task: the declared noise (known, the default) or an online estimate")
    v.add_argument("--mode", choices=LAYER_MODES, default=None, help="layer mode (default: nullspace, or the file's)")
    v.add_argument("--discretisation", choices=DISCRETISATIONS, default=None,
                   help="discrete (the default: keeps the bounds at every sample) or euler (the paper's map)")
    v.add_argument("--steps", type=int, default=100_000)
    v.add_argument("--k-c", type=float, default=None, dest="K_c",
                   help="the layer's error-correction gain K_c (default: the layer's, 10)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--policy", default="random",
                   help="'random', 'smooth' (a sinusoid per action), 'boundary' (pushes the nearest inequality), "
                        "or (built-in tasks) a run folder with model.zip")
    v.add_argument("--noise-law", default=None,
                   help="the true noise's law, with the declared mean and std: gaussian, student_t3, uniform, "
                        "bimodal (default: gaussian for a task, the declared model for a system file)")
    v.add_argument("--lag", default=None, metavar="RATE[,RATE...]",
                   help="declare a first-order lag actuator, v+ = v + RATE (u - v), one rate or one per joint "
                        "(velocity level; roscom_opt.fit_actuator estimates it). It tells the layer; the plant "
                        "stays the task's")
    v.add_argument("--delay", type=int, default=None, metavar="STEPS",
                   help="declare an actuator delay of STEPS samples (with --lag, both)")
    v.add_argument("--nominal-tol", type=float, default=NOMINAL_TOLERANCE, dest="nominal_tol",
                   help="a noise-free row past its tightened bound by more than this is not kept "
                        f"(default {NOMINAL_TOLERANCE:g}); the command exits 1 when any row is not kept")
    v.add_argument("--out", type=Path, default=Path("runs/verify"))

    c = sub.add_parser("codegen", help="export a constraint set's C code from a Python file that defines it",
                       description="FILE.py must define `manifold` (a ConstraintManifold) or `constraints` "
                                   "(a ConstraintSet, tightened here with --eta/--risk). The file is executed.")
    c.add_argument("file", type=Path, metavar="FILE.py",
                   help="Python file defining `manifold` or `constraints`; it is executed, so name only files "
                        "you trust")
    c.add_argument("--out", type=Path, default=Path("generated"),
                   help="folder for the C files; nothing is written outside it (default generated)")
    c.add_argument("--name", default=None,
                   help="a C identifier: base name of NAME.c and NAME.h (default roscom_manifold); with --controller "
                        "the prefix of every file, type and function of the controller (default roscom_controller)")
    c.add_argument("--controller", type=Path, default=None, metavar="DIR",
                   help="write a C controller into DIR instead: NAME_controller.h (the documented API: NAME_init, "
                        "NAME_step, NAME_set_offsets), its sources, main.c and a Makefile (docs/c_api.md). FILE.py "
                        "is a system file as `roscom verify --constraints` reads it, and its `layer_options` fix "
                        "dt, the level, the limits and the gains")
    c.add_argument("--eta", type=float, default=0.99,
                   help="safety probability when FILE.py defines `constraints` (default 0.99); "
                        "ignored for a `manifold`, which is already tightened")
    c.add_argument("--risk", choices=RISKS, default="cvar",
                   help="tightening when FILE.py defines `constraints` (default cvar); ignored for a `manifold`")
    c.add_argument("--example", default=None, metavar="FUNCTION",
                   help="also write a driver (main.c, Makefile) that calls FUNCTION on inputs from stdin or times it, one of "
                        "velocity_map, acceleration_map, discrete_velocity_map, discrete_acceleration_map, "
                        "discrete_acceleration_start, manifold_constraint, manifold_jacobian, constraint_values, constraint_rows, "
                        "viability_rows")
    return parser


def _train_config(args) -> TrainConfig:
    """Table defaults of the chosen env <- the --config file <- the command-line options."""
    data = read_config_file(args.config) if args.config is not None else {}
    overrides = {"env": args.env, "algo": args.algo, "seed": args.seed, "total_steps": args.total_steps,
                 "epochs": args.epochs, "n_steps": args.n_steps, "eta": args.eta, "risk": args.risk,
                 "noise": args.noise, "mode": args.mode, "discretisation": args.discretisation,
                 "eval_episodes": args.eval_episodes,
                 "tensorboard": args.tensorboard}
    data.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig.from_dict(data)


def _train(args, parser: argparse.ArgumentParser) -> None:
    from .experiments.training import resume, train

    progress = False if args.no_progress else None
    if args.resume is not None:
        # A resumed run keeps the config it started with: options that would change it are refused.
        given = [f"--{name.replace('_', '-')}" for name, value in vars(args).items()
                 if name not in ("command", "resume", "no_progress") and value is not None and value is not False]
        if given:
            parser.error(f"--resume takes the run's own config.json; drop {', '.join(given)}")
        resume(args.resume, progress=progress)
        return
    try:
        config = _train_config(args)
    except InvalidParameterError as exc:
        parser.error(str(exc))
    train(config, args.run_dir, progress=progress, overwrite=args.overwrite)


def _sweep(args, parser: argparse.ArgumentParser) -> int:
    from .experiments.backends import SweepInterrupted
    from .experiments.sweep import plan_sweep, run_sweep
    from .experiments.sweep_config import default_sweep_dir, load_sweep

    if args.workers is not None and args.workers <= 0:
        parser.error("--workers must be > 0")
    if args.address is not None and args.backend != "ray":
        parser.error("--address is for --backend ray")
    spec = load_sweep(args.configs)
    sweep_dir = args.out if args.out is not None else default_sweep_dir(spec)
    if args.dry_run:
        plan = plan_sweep(spec, sweep_dir)
        for run, state in plan:
            print(f"{run.key:<34} {state}")
        print(f"{len(plan)} runs -> {sweep_dir}; comparisons: {spec.comparisons}")
        return 0
    try:
        result = run_sweep(spec, sweep_dir, backend=args.backend, workers=args.workers, address=args.address,
                           export=args.export, allow_dirty=args.allow_dirty)
    except SweepInterrupted as exc:
        print(f"roscom: sweep interrupted ({signal.Signals(exc.signum).name}); the stopped runs keep their "
              f"checkpoints: run the same command again to resume them", file=sys.stderr)
        return 128 + exc.signum
    if not args.no_plot and any(r["status"] == "completed" for r in result.runs):
        from .experiments.plots import plot_sweep

        paths = plot_sweep(sweep_dir)
        print(f"wrote {len(paths)} figures to {paths[0].parent}" if paths else "no figures drawn")
    if args.export is not None:
        from .experiments.sweep_record import export_sweep

        print(f"copied {len(export_sweep(sweep_dir, args.export))} files to {args.export}")
    if not result.ok:
        print(f"roscom: error: {sum(r['status'] != 'completed' for r in result.runs)} run(s) did not complete; "
              f"see {sweep_dir / 'sweep.json'} and their train.log", file=sys.stderr)
        return 1
    return 0


def _verify(args) -> int:
    from .verify import POLICIES, verify, verify_system, write_report

    if args.steps <= 0:
        raise InvalidParameterError("--steps must be > 0")
    if not (math.isfinite(args.nominal_tol) and args.nominal_tol >= 0):
        raise InvalidParameterError(f"--nominal-tol must be finite and >= 0, got {args.nominal_tol!r}")
    overrides = {key: value for key, value in (("mode", args.mode), ("discretisation", args.discretisation),
                                                ("K_c", args.K_c)) if value is not None}
    if args.lag is not None or args.delay is not None:
        from .actuator import Actuator

        try:
            rate = [float(r) for r in args.lag.split(",")] if args.lag is not None else 1.0
        except ValueError as exc:
            raise InvalidParameterError(f"--lag must be a rate or comma-separated rates, got {args.lag!r}") from exc
        overrides["actuator"] = Actuator(rate[0] if isinstance(rate, list) and len(rate) == 1 else rate,
                                         args.delay or 0)
    _refuse_what_does_not_apply(args)
    eta, risk = 0.99 if args.eta is None else args.eta, args.risk or "cvar"
    if args.constraints is not None:
        from .plant_task import DECLARED
        from .system_file import load_system

        if args.policy not in POLICIES:
            raise InvalidParameterError(f"--policy must be one of {POLICIES} with --constraints, got {args.policy!r}")
        system = load_system(args.constraints, eta=eta, risk=risk)
        if system.tightened_in_file and (args.eta is not None or args.risk is not None):
            raise InvalidParameterError(f"{args.constraints} defines a tightened `manifold`: --eta and --risk do not "
                                        "apply (define `constraints` to tighten them here)")
        law = args.noise_law or DECLARED
        reports = verify_system(system, policy=args.policy, steps=args.steps, seed=args.seed, noise_law=law,
                                nominal_tolerance=args.nominal_tol, method=args.method, **overrides)
        title = f"{args.constraints.name} {args.method} {args.policy} {law} ({args.steps} steps)"
    else:
        from .experiments.evaluation import load_run
        from .experiments.registry import ENVIRONMENTS
        from .wrappers import make_safe_env

        import roscom_envs  # noqa: F401  (registers the tasks)

        name, law = args.env or "circle", args.noise_law or "gaussian"
        env = make_safe_env(ENVIRONMENTS[name].env_id, method=args.method, risk=risk, eta=eta,
                            noise=args.noise or "known", env_kwargs={"noise_law": law}, **overrides)
        policy = args.policy
        if policy not in POLICIES:
            # Loading a checkpoint executes code: only from the folder named on the command line.
            _, policy = load_run(Path(policy))
        reports = verify(env, policy=policy, steps=args.steps, seed=args.seed, nominal_tolerance=args.nominal_tol)
        title = f"{name} {args.method} {'none' if args.method == 'atacom' else risk} eta={eta} {law} ({args.steps} steps)"
    width = max(len("constraint"), *(len(r.name) for r in reports))
    print(f"{'constraint':{width}s} {'kind':10s} {'steps':>8s} {'viol.':>6s} {'rate':>8s} {'upper95':>8s} "
          f"{'promised':>8s} {'worst':>9s}  kept  {'nominal':>7s} {'worst':>9s}  {'binding':>7s} {'predicted':>9s}")
    for r in reports:
        binding = "-" if r.box_binding_steps is None else str(r.box_binding_steps)
        predicted = "-" if r.worst_predicted_excess is None else f"{r.worst_predicted_excess:9.2e}"
        print(f"{r.name:{width}s} {r.kind:10s} {r.steps:8d} {r.violations:6d} {r.rate:8.5f} {r.upper_95:8.5f} "
              f"{r.promised:8.5f} {r.worst_excess:9.2e}  {'yes' if r.kept else 'NO ':3s}  {r.nominal_violations:7d} "
              f"{r.worst_nominal_excess:9.2e}  {binding:>7s} {predicted:>9s}")
    print("(viol., worst: the true, noisy constraint; nominal, worst: the noise-free row past its tightened bound; "
          "binding, predicted: steps on which the map predicted the row past its bound, the limits binding, "
          "and the worst such forecast)")
    if reports[0].plant_mismatch_steps:
        print(f"the plant departed from the layer's model on {reports[0].plant_mismatch_steps} steps "
              "(PlantMismatchWarning): declare its actuator (--lag, --delay; roscom_opt.fit_actuator)")
    print(f"wrote {write_report(reports, args.out, title)}")
    failed = [r for r in reports if not r.kept]
    for r in failed:
        print(f"roscom verify: {r.name} not kept: {'; '.join(r.reasons)}", file=sys.stderr)
    return 1 if failed else 0


def _refuse_what_does_not_apply(args) -> None:
    """An option that would be ignored is an error: the run must be the one the command line describes."""
    if args.method == "atacom" and args.risk is not None:
        raise InvalidParameterError("--risk does not apply to --method atacom (ATACOM does not tighten: risk none)")
    if args.noise is not None and args.constraints is not None:
        raise InvalidParameterError("--noise applies to built-in tasks only: a system file declares its noise")
    if args.noise == "online" and args.method == "atacom":
        raise InvalidParameterError("--noise online applies to ROSCOM only (ATACOM uses no noise estimate)")


def _codegen(args) -> None:
    import runpy

    from .constraints import ConstraintSet
    from .manifold import ConstraintManifold

    if not args.file.is_file():
        raise FileNotFoundError(f"no such file: {args.file}")
    if args.controller is not None:
        from .controller import write_controller
        from .system_file import load_system

        if args.example:
            raise InvalidParameterError("--controller writes its own main.c; leave out --example")
        name = "roscom_controller" if args.name is None else args.name
        written = write_controller(load_system(args.file, eta=args.eta, risk=args.risk), args.controller, name)
        print(f"wrote {len(written)} files to {args.controller}: {name}_controller.h is the API (docs/c_api.md); "
              f"run make there for the example loop")
        return
    args.name = "roscom_manifold" if args.name is None else args.name
    namespace = runpy.run_path(str(args.file))
    manifold = namespace.get("manifold")
    if manifold is None and isinstance(namespace.get("constraints"), ConstraintSet):
        manifold = namespace["constraints"].tighten(eta=args.eta, risk=args.risk)
    if not isinstance(manifold, ConstraintManifold):
        raise InvalidParameterError(f"{args.file} defines neither `manifold` (ConstraintManifold) nor "
                                    "`constraints` (ConstraintSet)")
    if args.example:
        manifold.write_c_example(args.out, function=args.example, name=args.name)
        print(f"wrote {args.out}/{args.name}.c, {args.name}.h, main.c and Makefile (run make there)")
    else:
        print(f"wrote {manifold.generate_c(args.out, name=args.name)} and its header")


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "train":
            _train(args, parser)
        elif args.command == "evaluate":
            from .experiments.evaluation import evaluate_run, format_summary

            if args.episodes is not None and args.episodes <= 0:
                parser.error("--episodes must be > 0")
            result = evaluate_run(args.run_dir, episodes=args.episodes, seed=args.seed, video=args.video,
                                  video_episodes=args.video_episodes)
            print(format_summary(result))
            print(f"wrote {args.run_dir / 'evaluation.json'}" + (f" and {args.video}" if args.video else ""))
        elif args.command == "plot" and len(args.run_dirs) == 1 and (args.run_dirs[0] / "sweep.json").is_file():
            from .experiments.plots import plot_sweep

            for path in plot_sweep(args.run_dirs[0], args.out):
                print(f"wrote {path}")
        elif args.command == "plot":
            from .experiments.plots import plot_runs

            out = args.out
            if out is None:
                single = len(args.run_dirs) == 1
                out = args.run_dirs[0] / "learning_curve.png" if single else Path("learning_curves.png")
            print(f"wrote {plot_runs(args.run_dirs, out, x=args.x)}")
        elif args.command == "demo":
            from .experiments.demo import run_demo

            if args.total_steps <= 0:
                parser.error("--total-steps must be > 0")
            run_demo(args.total_steps, args.run_dir, seed=args.seed, progress=False if args.no_progress else None)
        elif args.command == "sweep":
            return _sweep(args, parser)
        elif args.command == "verify":
            return _verify(args)
        elif args.command == "codegen":
            _codegen(args)
    except (FileNotFoundError, FileExistsError) as exc:
        print(f"roscom: error: {exc}", file=sys.stderr)
        return 1
    except (InvalidParameterError, MissingDependencyError, UnsafePathError) as exc:
        print(f"roscom: error: {exc}", file=sys.stderr)
        return 2
    except (CodegenError, CheckpointError) as exc:
        print(f"roscom: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, TrainingInterrupted) else signal.SIGINT
        print(f"roscom: interrupted ({signal.Signals(signum).name}); the run folder keeps the epochs written so "
              "far and its last checkpoint (continue with: roscom train --resume RUN_DIR)", file=sys.stderr)
        return 128 + signum
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
