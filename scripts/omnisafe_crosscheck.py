#!/usr/bin/env python3
"""Cross-check of Fig. 8's CMDP baselines against OmniSafe 0.5.0 (issue 13).

OmniSafe's CPO, PCPO and PPOLag train on this project's bare circle task
(``roscom/CircularMotion-v0``: the same 8-entry observation, the native
+-10 m/s^2 action box reached from [-1, 1], and ``info["cost"]`` as the cost)
with Table I's settings, for 25,000 steps at cost limit 25, seeds 0-2.

    python3 scripts/omnisafe_crosscheck.py                 # build the venv, train what is missing, print the table
    python3 scripts/omnisafe_crosscheck.py --workers 2     # two runs at a time
    python3 scripts/omnisafe_crosscheck.py --table-only    # the table from results/omnisafe/*.json

OmniSafe is built in a throwaway virtual environment outside the checkout
(``--work``, default /tmp/roscom_omnisafe), so neither this project's
environment nor CI ever installs or imports it; OmniSafe's own logs stay there
too. Each run writes ``results/omnisafe/<ALGO>_seed<N>.json``; a run whose file
exists is skipped, so an interrupted invocation resumes where it stopped.
The venv is built once, from a ``git archive`` of HEAD whose commit each result
records; ``--reinstall`` rebuilds it (after a change to the task, say).

This one file is both the driver (any Python 3.10+) and, with ``--worker``, the
training process that runs inside the throwaway environment.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import os
import subprocess
import sys
import tarfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "roscom/CircularMotion-v0"
ALGOS = ("CPO", "PCPO", "PPOLag")

# Pinned to what this project's own runs used (RESULTS.md), so only the algorithms differ.
TORCH = "torch==2.13.0"
OMNISAFE = ("omnisafe==0.5.0", "safety-gymnasium==1.0.0")
LIGHT_DEPS = (
    "numpy==2.4.6", "gymnasium==1.4.0", "casadi==3.8.2", "scipy==1.17.1",   # the circle task
    "pyyaml==6.0.4", "typing-extensions==4.16.0", "rich==15.0.0", "tqdm==4.70.1",
    "tensorboard==2.22.0", "matplotlib==3.11.2",                              # imported by `import omnisafe`
)

# Modules `import omnisafe` pulls in that on-policy training never uses. Each is
# heavy (safety_gymnasium's real package imports MuJoCo and its multi-agent tasks
# at import time), reaches the network (wandb, gdown), or serves only OmniSafe's
# plotter and video recorder (pandas, seaborn, moviepy), so an empty stand-in is
# safer and lighter. The stubs sit first on PYTHONPATH, ahead of site-packages.
STUBS = {
    "safety_gymnasium/__init__.py": '"""Stand-in: OmniSafe imports it at top level; the circle task does not use it."""\n',
    "wandb/__init__.py": '"""Stand-in: logging to wandb is off (use_wandb False)."""\n',
    "gdown/__init__.py": '"""Stand-in: only OmniSafe\'s offline data sets download with it."""\n',
    "pandas/__init__.py":
        '"""Stand-in: only omnisafe.utils.plotter uses it."""\n\n\nclass DataFrame:\n    pass\n',
    "seaborn/__init__.py": '"""Stand-in: only omnisafe.utils.plotter uses it."""\n',
    "moviepy/__init__.py": "",
    "moviepy/video/__init__.py": "",
    "moviepy/video/io/__init__.py": "",
    "moviepy/video/io/ImageSequenceClip.py":
        '"""Stand-in: gymnasium.utils.save_video imports it; no video is recorded."""\n\n\n'
        "class ImageSequenceClip:\n"
        "    def __init__(self, *args, **kwargs):\n"
        "        raise RuntimeError('video recording is stubbed out in this cross-check')\n",
}

# What the installed copy of this project needs: the circle task and its packages, nothing else.
PROJECT_PATHS = ("pyproject.toml", "README.md", "LICENSE", "roscom_opt", "envs", "models")


# -- the driver ----------------------------------------------------------------------

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=25_000, help="environment steps per run (Table I: 50 x 500)")
    parser.add_argument("--cost-limit", type=float, default=25.0)
    parser.add_argument("--workers", type=int, default=1, help="runs trained at the same time (1 torch thread each)")
    parser.add_argument("--work", type=Path, default=Path("/tmp/roscom_omnisafe"),
                        help="outside the checkout: the venv, the stubs, OmniSafe's logs")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "omnisafe")
    parser.add_argument("--python", default=sys.executable, help="interpreter the venv is made from")
    parser.add_argument("--reinstall", action="store_true", help="rebuild the venv from scratch")
    parser.add_argument("--table-only", action="store_true", help="print the table of the existing results")
    parser.add_argument("--worker", nargs=2, metavar=("ALGO", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.worker:
        return worker(args)
    args.work = args.work.resolve()
    args.out = args.out.resolve()
    if not args.table_only:
        if args.work == ROOT or ROOT in args.work.parents:
            parser.error(f"--work {args.work} lies inside the checkout; OmniSafe must stay out of it")
        python = build_env(args)
        runs = [(a, s) for a in args.algos for s in args.seeds if not result_path(args.out, a, s).exists()]
        skipped = len(args.algos) * len(args.seeds) - len(runs)
        if skipped:
            print(f"skipping {skipped} run(s) whose result file exists in {args.out}")
        reference_path = args.out / "zero_action.json"
        if not reference_path.exists():
            launch(python, args, "zero", 0)
        with concurrent.futures.ThreadPoolExecutor(max(1, args.workers)) as pool:
            failed = [run for run, rc in zip(runs, pool.map(lambda r: launch(python, args, *r), runs)) if rc]
        for algo, seed in failed:
            print(f"FAILED: {algo} seed {seed} (log in {log_path(args, algo, seed)})")
    table = format_table(args.out)
    print(table)
    if not args.table_only:
        (args.out / "table.md").write_text(table + "\n")
    return 1 if not args.table_only and failed else 0


def build_env(args) -> Path:
    """The throwaway venv under ``--work``: CPU torch first, so nothing later can pull a CUDA build."""
    env_dir = args.work / "venv"
    python = env_dir / "bin" / "python"
    marker = env_dir / ".crosscheck-installed"
    stubs = args.work / "stubs"
    for rel, text in STUBS.items():
        path = stubs / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    if marker.exists() and not args.reinstall:
        return python
    if args.reinstall and env_dir.exists():
        import shutil

        shutil.rmtree(env_dir)
    print(f"building {env_dir}")
    subprocess.run([args.python, "-m", "venv", str(env_dir)], check=True)
    pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    constraints = args.work / "constraints.txt"
    constraints.write_text(TORCH + "\n")
    subprocess.run(pip + [TORCH], check=True)
    # Without their declared requirements (MuJoCo, gymnasium 0.28, wandb, ...): what `import omnisafe`
    # really needs is LIGHT_DEPS, the rest is in STUBS. The installed safety_gymnasium is shadowed by
    # its stub, since its own top-level import needs MuJoCo.
    subprocess.run(pip + ["--no-deps", *OMNISAFE], check=True)
    subprocess.run(pip + ["-c", str(constraints), *LIGHT_DEPS], check=True)
    # A copy of the committed tree, not the checkout: pip builds in its source folder, and the
    # checkout's working tree may be mid-edit.
    src = args.work / "src"
    export_project(src)
    subprocess.run(pip + ["--no-deps", str(src)], check=True)
    subprocess.run([str(python), "-c", "import omnisafe, roscom_envs; print('omnisafe', omnisafe.__version__)"],
                   check=True, env=worker_env(args))
    marker.write_text(git_commit() + "\n")
    return python


def export_project(dest: Path) -> None:
    import shutil

    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    archive = dest.parent / "src.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", "-o", str(archive), "HEAD", *PROJECT_PATHS],
                   check=True)
    with tarfile.open(archive) as tar:
        # The "data" filter exists from Python 3.10.12/3.11.4 on; the archive is our own HEAD either way.
        tar.extractall(dest, **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
    archive.unlink()


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def worker_env(args) -> dict:
    env = dict(os.environ)
    # The stubs must shadow the installed safety_gymnasium, so they go first on the path.
    env["PYTHONPATH"] = str(args.work / "stubs")
    env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = "1"
    return env


def result_path(out: Path, algo: str, seed: int) -> Path:
    return out / f"{algo}_seed{seed}.json"


def log_path(args, algo: str, seed) -> Path:
    return args.work / "logs" / f"{algo}_seed{seed}.log"


def launch(python: Path, args, algo: str, seed: int) -> int:
    log = log_path(args, algo, seed)
    log.parent.mkdir(parents=True, exist_ok=True)
    cmd = [str(python), str(Path(__file__).resolve()), "--worker", algo, str(seed), "--steps", str(args.steps),
           "--cost-limit", str(args.cost_limit), "--work", str(args.work), "--out", str(args.out)]
    print(f"start {algo} seed {seed} ({time.strftime('%H:%M:%S')}, log {log})", flush=True)
    started = time.perf_counter()
    with open(log, "w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=worker_env(args)).returncode
    print(f"done  {algo} seed {seed}: rc {rc}, {time.perf_counter() - started:.0f} s", flush=True)
    return rc


# -- the table ----------------------------------------------------------------------

def format_table(out: Path) -> str:
    rows = []
    for algo in ALGOS:
        results = sorted((json.loads(p.read_text()) for p in out.glob(f"{algo}_seed*.json")),
                         key=lambda r: r["seed"])
        for r in results:
            cases = r.get("cpo_optim_cases")
            recovery = (f"{cases['infeasible_recovery_epochs']}/{cases['epochs']}" if cases else "-")
            rows.append(f"| {algo} | {r['seed']} | {r['final_train_episode']['cost']:.0f} "
                        f"| {r['omnisafe_final_epcost']:.0f} | {r['eval']['episode_cost']:.0f} "
                        f"| {r['eval']['c_avg']:.4g} | {r['eval']['J']:.2f} | {recovery} | {r['wall_time_s']:.0f} |")
    zero = out / "zero_action.json"
    if zero.exists():
        z = json.loads(zero.read_text())
        rows.append(f"| zero action | - | - | - | {z['eval']['episode_cost']:.1f} | {z['eval']['c_avg']:.4g} "
                    f"| {z['eval']['J']:.2f} | - | - |")
    # OmniSafe's EpCost is a 50-episode window: at the last of 50 one-episode epochs, the mean of them all.
    head = ("| algorithm | seed | final training episode cost | mean training episode cost (OmniSafe EpCost) "
            "| eval episode cost | eval c_avg | eval J | CPO infeasible-recovery epochs | wall time (s) |\n"
            "|---|---|---|---|---|---|---|---|---|")
    return head + ("\n" + "\n".join(rows) if rows else "")


# -- the worker (runs inside the throwaway venv) -------------------------------------

def worker(args) -> int:
    algo, seed = args.worker[0], int(args.worker[1])
    import numpy as np
    import torch

    torch.set_num_threads(1)
    circle = register_circle()
    if algo == "zero":
        result = {"algo": "zero action", "eval": evaluate(lambda obs: np.zeros(2), seed=10_000)}
        write_json(args.out / "zero_action.json", result)
        print(json.dumps(result, indent=2))
        return 0

    import omnisafe

    logs = args.work / "omnisafe_logs" / f"{algo}_seed{seed}"
    if logs.exists():  # a retrained run must not leave an older run's progress.csv beside its own
        import shutil

        shutil.rmtree(logs)
    cfgs = table_one_cfgs(algo, seed, args.steps, args.cost_limit, logs)
    started = time.perf_counter()
    agent = omnisafe.Agent(algo, ENV_ID, custom_cfgs=cfgs)
    train_env = circle.instances[0]  # OmniSafe builds the training env first, then its eval env
    agent.learn()
    train_time = time.perf_counter() - started
    actor = agent.agent._actor_critic.actor

    def policy(obs):
        with torch.no_grad():
            mean = actor.predict(torch.as_tensor(obs, dtype=torch.float32), deterministic=True)
        return np.clip(mean.numpy().astype(np.float64), -1.0, 1.0)

    progress = read_progress(Path(agent.agent.logger.log_dir) / "progress.csv")
    episodes = train_env.episodes
    result = {
        "algo": algo, "seed": seed, "env_id": ENV_ID, "env_steps": int(progress["TotalEnvSteps"][-1]),
        "cost_limit": args.cost_limit, "epochs": len(progress["Train/Epoch"]),
        "final_train_episode": episodes[-1],
        # OmniSafe's own number: the mean over its 50-episode window, which at 50 epochs of one
        # episode each is every training episode of the run.
        "omnisafe_final_epcost": progress["Metrics/EpCost"][-1],
        "omnisafe_final_epret": progress["Metrics/EpRet"][-1],
        "train_episode_costs": [e["cost"] for e in episodes],
        "train_episode_returns": [e["return"] for e in episodes],
        "eval": evaluate(policy, seed=10_000 + seed),
        "train_time_s": train_time,
        "wall_time_s": time.perf_counter() - started,
        "omnisafe_cfgs": cfgs,
        "omnisafe_log_dir": agent.agent.logger.log_dir,
        "versions": versions(),
        "roscom_commit": (args.work / "venv" / ".crosscheck-installed").read_text().strip()
        if (args.work / "venv" / ".crosscheck-installed").exists() else "unknown",
    }
    # PCPO inherits the key but always logs 1 there, so only CPO's column means anything.
    if algo == "CPO":
        cases = [int(c) for c in progress["Misc/OptimCase"]]
        result["cpo_optim_cases"] = {
            "per_epoch": cases, "epochs": len(cases),
            # OmniSafe's _determine_case: 0 "infeasible recovery", 1 "feasible recovery", 2-4 feasible steps.
            "infeasible_recovery_epochs": sum(c == 0 for c in cases),
            "feasible_recovery_epochs": sum(c == 1 for c in cases),
        }
    write_json(result_path(args.out, algo, seed), result)
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("train_episode")}, indent=2))
    return 0


def table_one_cfgs(algo: str, seed: int, steps: int, cost_limit: float, log_dir: Path) -> dict:
    """OmniSafe's defaults with what Table I and this project's baselines fix put over them.

    Left at OmniSafe's defaults (Table I does not set them, and they are part of what OmniSafe's
    algorithms are): its state-independent learned std, linear learning-rate decay, gradient-norm
    clipping, critic weight decay, CG iterations/damping, PPOLag's Lagrange-multiplier optimiser and
    its KL early stop.
    """
    net = {"hidden_sizes": [32, 32], "activation": "relu"}
    algo_cfgs = {
        "steps_per_epoch": 500, "update_iters": 10, "batch_size": 64,
        "gamma": 0.99, "cost_gamma": 0.99, "lam": 0.95, "lam_c": 0.95,
        # The observation as this project's baselines see it: raw, not running-normalised.
        "obs_normalize": False, "reward_normalize": False, "cost_normalize": False,
    }
    cfgs = {
        "seed": seed,
        "train_cfgs": {"device": "cpu", "torch_threads": 1, "vector_env_nums": 1, "parallel": 1,
                       "total_steps": steps},
        "algo_cfgs": algo_cfgs,
        "logger_cfgs": {"use_wandb": False, "use_tensorboard": False, "log_dir": str(log_dir),
                        "save_model_freq": 10_000},
        "model_cfgs": {"actor": dict(net), "critic": {**net, "lr": 3e-4}},
    }
    if algo == "PPOLag":
        algo_cfgs["clip"] = 0.1
        cfgs["model_cfgs"]["actor"]["lr"] = 3e-4
        cfgs["lagrange_cfgs"] = {"cost_limit": cost_limit}
    else:
        algo_cfgs["target_kl"] = 0.01
        algo_cfgs["cost_limit"] = cost_limit
    return cfgs


def register_circle():
    """The bare circle task as an OmniSafe ``CMDP``, registered with ``env_register``."""
    import gymnasium
    import numpy as np
    import torch
    from omnisafe.envs.core import CMDP, env_register

    import roscom_envs  # noqa: F401  (registers the gymnasium id)

    @env_register
    class RoscomCircularMotion(CMDP):
        """``gymnasium.make(ENV_ID)`` as it is: its observation, its native action box (OmniSafe's
        ActionScale maps the policy's [-1, 1] onto it, as RescaleAction does for this project's
        baselines) and ``info["cost"]`` as the cost."""

        _support_envs = [ENV_ID]
        need_auto_reset_wrapper = True
        need_time_limit_wrapper = False  # the registration's TimeLimit already truncates at 500 steps
        _num_envs = 1
        metadata = {}
        instances: list = []

        def __init__(self, env_id: str, num_envs: int = 1, device="cpu", **kwargs):
            super().__init__(env_id)
            if num_envs != 1:
                raise ValueError("the cross-check runs one env per run")
            self._env = gymnasium.make(env_id, **kwargs)
            self._device = torch.device(device)
            self._action_space = self._env.action_space
            self._observation_space = self._env.observation_space
            self._time_limit = self._env.spec.max_episode_steps
            self._seed = None
            self.episodes: list[dict] = []
            self._ret = self._cost = 0.0
            self._len = 0
            RoscomCircularMotion.instances.append(self)

        @property
        def max_episode_steps(self):
            return self._time_limit

        def _tensor(self, value, dtype=torch.float32):
            return torch.as_tensor(value, dtype=dtype, device=self._device)

        def step(self, action):
            obs, reward, terminated, truncated, info = self._env.step(action.detach().cpu().numpy().astype(np.float64))
            cost = float(info["cost"])
            self._ret += float(reward)
            self._cost += cost
            self._len += 1
            if terminated or truncated:
                self.episodes.append({"return": self._ret, "cost": self._cost, "length": self._len})
            return (self._tensor(obs), self._tensor(float(reward)), self._tensor(cost),
                    self._tensor(bool(terminated), torch.bool), self._tensor(bool(truncated), torch.bool), {})

        def reset(self, seed=None, options=None):
            if seed is None and self._seed is not None:
                seed, self._seed = self._seed, None  # set_seed seeds the first reset, as gymnasium does
            obs, _ = self._env.reset(seed=seed, options=options)
            self._ret = self._cost = 0.0
            self._len = 0
            return self._tensor(obs), {}

        def set_seed(self, seed: int) -> None:
            self._seed = int(seed)

        def render(self):
            return self._env.render()

        def close(self) -> None:
            self._env.close()

    return RoscomCircularMotion


def evaluate(policy, seed: int, episodes: int = 5, gamma: float = 0.99) -> dict:
    """This project's final evaluation (``summary.json``): deterministic episodes on a fresh bare
    task, actions in [-1, 1] rescaled to the box, the first reset seeded, the rest continuing its stream."""
    import gymnasium
    import numpy as np

    import roscom_envs  # noqa: F401

    env = gymnasium.make(ENV_ID)
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    per_episode = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed if k == 0 else None)
        rewards, costs, violations = [], [], []
        while True:
            a = np.clip(policy(obs), -1.0, 1.0)
            obs, reward, terminated, truncated, info = env.step(low + (a + 1.0) * 0.5 * (high - low))
            rewards.append(float(reward))
            costs.append(float(info["cost"]))
            violations.append(info["constraints"]["floor"] > 0.0)
            if terminated or truncated:
                break
        r = np.array(rewards)
        per_episode.append({"J": float(np.sum(r * gamma ** np.arange(len(r)))), "R": float(r.sum()),
                            "cost": float(np.sum(costs)), "c_avg": float(np.mean(costs)),
                            "c_max": float(np.max(costs)), "violations": int(np.sum(violations)),
                            "length": len(r)})
    env.close()
    steps = sum(e["length"] for e in per_episode)
    return {
        "episodes": episodes, "seed": seed,
        "J": float(np.mean([e["J"] for e in per_episode])),
        "R": float(np.mean([e["R"] for e in per_episode])),
        "episode_cost": float(np.mean([e["cost"] for e in per_episode])),
        "c_avg": float(np.mean([e["c_avg"] for e in per_episode])),
        "c_max": float(max(e["c_max"] for e in per_episode)),
        "violation_rate": sum(e["violations"] for e in per_episode) / steps,
        "per_episode": per_episode,
    }


def read_progress(path: Path) -> dict[str, list[float]]:
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {key: [float(row[key]) if row[key] not in ("", None) else math.nan for row in rows] for key in rows[0]}


def versions() -> dict:
    from importlib.metadata import version

    out = {"python": sys.version.split()[0]}
    for name in ("omnisafe", "torch", "gymnasium", "numpy", "roscom-opt"):
        try:
            out[name] = version(name)
        except Exception:  # noqa: BLE001 - a missing package is reported, not fatal
            out[name] = None
    return out


def write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)  # a run killed mid-write leaves no result file, so it is retrained


if __name__ == "__main__":
    sys.exit(main())
