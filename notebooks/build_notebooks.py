"""Writes the exploratory notebooks from the cell sources below, without outputs.

The notebooks are committed; this script is how they are edited, so that their
code is reviewable as plain Python. Run: python notebooks/build_notebooks.py
"""
from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).parent

SAFETY_BOUNDS = [
    ("md", """# 01 · Safety bounds: VaR, CVaR and Cantelli

A noisy inequality `g(q) + eps <= 0`, `eps ~ N(mu, sigma^2)`, is tightened to `g(q) <= b`.
This notebook draws how `b` depends on `eta`, `mu` and `sigma` (the paper's Fig. 2-5),
checks each formula by Monte Carlo, and draws the circle with its VaR and CVaR bands (Fig. 6).
`ROSCOM_NB_SAMPLES` sets the Monte Carlo budget."""),
    ("code", """import os
import numpy as np
import matplotlib.pyplot as plt
import roscom_opt as ro

SAMPLES = int(os.environ.get("ROSCOM_NB_SAMPLES", "200000"))
rng = np.random.default_rng(0)"""),
    ("md", "## The margin against the safety probability, mean and standard deviation"),
    ("code", """etas = np.linspace(0.80, 0.999, 200)
fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
for measure in ("var", "cvar", "cantelli"):
    axes[0].plot(etas, ro.risk.inequality_bound(0.0, 0.05, etas, measure), label=measure)
mus = np.linspace(-0.1, 0.1, 50)
sigmas = np.linspace(0.0, 0.1, 50)
for measure in ("var", "cvar"):
    axes[1].plot(mus, ro.risk.inequality_bound(mus, 0.05, 0.99, measure), label=measure)
    axes[2].plot(sigmas, ro.risk.inequality_bound(0.0, sigmas, 0.99, measure), label=measure)
for ax, xl in zip(axes, ("eta (sigma = 0.05)", "mean (eta = 0.99)", "std (eta = 0.99)")):
    ax.set_xlabel(xl); ax.set_ylabel("bound b on g"); ax.legend()
fig.tight_layout()"""),
    ("md", "## Monte Carlo check: at `g = b`, how often does `g + eps <= 0` hold?"),
    ("code", """for measure in ("var", "cvar", "cantelli"):
    for eta in (0.9, 0.99):
        b = float(ro.risk.inequality_bound(0.0, 0.05, eta, measure))
        eps = rng.normal(0.0, 0.05, SAMPLES)
        held = np.mean(b + eps <= 0.0)
        se = np.sqrt(held * (1 - held) / SAMPLES)
        print(f"{measure:9s} eta={eta}: P(hold) = {held:.4f} +- {2*se:.4f}  (promised >= {eta})")"""),
    ("md", """## Equalities: the split band against the exact two-sided band

`|f + eps| <= delta` with probability `eta`. The exact band is wider (less conservative)."""),
    ("code", """delta = 0.2
for measure in ("var", "cvar", "exact"):
    lo, hi = ro.risk.equality_band(0.0, 0.05, 0.99, tolerance=delta, measure=measure)
    eps = rng.normal(0.0, 0.05, SAMPLES)
    held = np.mean(np.abs(hi + eps) <= delta)
    print(f"{measure:6s}: f in [{lo:+.6f}, {hi:+.6f}]   P(|f+eps| <= delta) at the edge = {held:.4f}")"""),
    ("md", "## The circle of Fig. 6: the mean surface with its VaR and CVaR eta-bands"),
    ("code", """theta = np.linspace(0, 2 * np.pi, 400)
fig, ax = plt.subplots(figsize=(5, 5))
ax.plot(np.cos(theta), np.sin(theta), "b", label="constraint")
samples = 1 + rng.normal(0, 0.05, 400)
ax.scatter(samples * np.cos(theta), samples * np.sin(theta), s=3, c="b", alpha=0.4, label="noisy draws")
for measure, colour in (("var", "g"), ("cvar", "r")):
    lo, hi = ro.risk.equality_band(0.0, 0.05, 0.99, tolerance=0.0, measure=measure)
    for edge in (lo, hi):
        ax.plot((1 - edge) * np.cos(theta), (1 - edge) * np.sin(theta), colour, lw=1)
    ax.plot([], [], colour, label=f"{measure} band")
ax.set_aspect("equal"); ax.legend(loc="lower left", fontsize=8)"""),
]

DEFINE_CONSTRAINT = [
    ("md", """# 02 · Define your own constraint

A 2-link planar arm must keep its tip out of a disc-shaped obstacle whose position is
measured by a noisy sensor. We write the constraint symbolically, tighten it, look at
the tightened set, step random exploration through the safety layer, and export C.
`ROSCOM_NB_STEPS` sets how many steps to simulate."""),
    ("code", """import os, subprocess, tempfile
from pathlib import Path
import casadi as ca
import numpy as np
import matplotlib.pyplot as plt
import roscom_opt as ro

STEPS = int(os.environ.get("ROSCOM_NB_STEPS", "3000"))
L1, L2, RADIUS = 0.6, 0.5, 0.15"""),
    ("md", "## The constraint: the tip stays outside the disc; the disc centre `p` is measured with 1 cm noise"),
    ("code", """q = ca.SX.sym("q", 2)
p = ca.SX.sym("p", 2)                      # measured obstacle centre
tip = ca.vertcat(L1 * ca.cos(q[0]) + L2 * ca.cos(q[0] + q[1]), L1 * ca.sin(q[0]) + L2 * ca.sin(q[0] + q[1]))
distance = ca.norm_2(tip - p)
cs = ro.ConstraintSet(q, p=p)
# RADIUS - distance + eps <= 0; the centre's noise moves the distance by about its std
cs.add_inequality("obstacle", RADIUS - distance, noise=ro.Gaussian(0.0, 0.01))
cs.add_inequality("elbow_limit", q[1] ** 2 - 2.5 ** 2)
m = cs.tighten(eta=0.99, risk="cvar")
print(m.bounds)"""),
    ("md", "## The tightened set in joint space"),
    ("code", """centre = np.array([0.7, 0.4])
grid = np.linspace(-np.pi, np.pi, 181)
Q0, Q1 = np.meshgrid(grid, grid)
values = m.functions["constraint_values"]
g = np.array([np.array(values([a, b], [], centre)).ravel()[0] for a, b in zip(Q0.ravel(), Q1.ravel())]).reshape(Q0.shape)
fig, ax = plt.subplots(figsize=(5, 4))
ax.contourf(Q0, Q1, g <= 0, levels=[-0.5, 0.5, 1.5], colors=["#f4cccc", "#d9ead3"])
ax.contour(Q0, Q1, g, levels=[m.bounds["obstacle"][1], 0.0], colors=["r", "k"], linestyles=["-", "--"])
ax.set_xlabel("q0"); ax.set_ylabel("q1"); ax.set_title("green: outside the disc; red: tightened boundary")"""),
    ("md", "## Random exploration through the safety layer"),
    ("code", """layer = ro.SafetyLayer(m, dt=0.01, velocity_limit=2.0)
qv = np.array([0.0, 0.3])
layer.reset(qv, p=centre)
rng = np.random.default_rng(0)
trace, worst = [], -np.inf
for _ in range(STEPS):
    qv = qv + 0.01 * layer.command(rng.uniform(-1, 1, layer.action_dim), qv, p=centre)
    trace.append(qv.copy())
    worst = max(worst, float(np.array(values(qv, [], centre)).ravel()[0]))
trace = np.array(trace)
ax.plot(trace[:, 0], trace[:, 1], lw=0.6, label="exploration")
ax.legend(loc="lower right", fontsize=7)
print(f"largest obstacle value {worst:.4f} <= tightened bound {m.bounds['obstacle'][1]:.4f}")
fig  # last, so that the figure with the path is shown"""),
    ("md", "## Export to C and call it from a standalone controller"),
    ("code", """out = Path(tempfile.mkdtemp()) / "arm_c"
m.write_c_example(out, function="velocity_map")
print(sorted(x.name for x in out.iterdir()))
if subprocess.run(["make", "-s"], cwd=out).returncode == 0:
    fn = m.functions["velocity_map"]
    # inputs in the Function's order: q, s, x, p, r, dx, N_prev, alpha, K_c, v_max
    args = [qv, layer.slack, [], centre, m.offsets, [], layer.outputs["N"], np.full(layer.action_dim, 0.5), [10.0], [2.0, 2.0]]
    stdin = " ".join(repr(float(v)) for a in args for v in np.ravel(a))
    run = subprocess.run([str(out / "controller")], input=stdin, capture_output=True, text=True)
    print(run.stdout or run.stderr)
    args[6] = args[6].reshape(layer.action_dim, -1).T  # N_prev as a matrix (column-major in C)
    print("Python path u:", np.array(fn(*args)[0]).ravel())"""),
]


TRAIN_CIRCLE = [
    ("md", """# 03 · ROSCOM-PPO against ATACOM-PPO on the circle

A short training of both on `roscom/CircularMotion-v0`, with the paper's Table I
hyper-parameters, then their learning curves (J and c_avg per epoch).
`ROSCOM_NB_TRAIN_STEPS` sets the budget per algorithm (the full Table I budget is 25000)."""),
    ("code", """import os, tempfile, json
from pathlib import Path
from IPython.display import Image, display
from roscom_opt.experiments import TrainConfig, train, plot_runs

STEPS = int(os.environ.get("ROSCOM_NB_TRAIN_STEPS", "10000"))
root = Path(tempfile.mkdtemp())
summaries = {}
for algo in ("roscom-ppo", "atacom-ppo"):
    config = TrainConfig.for_env("circle", algo=algo, seed=0, total_steps=STEPS, n_steps=min(500, STEPS))
    summaries[algo] = train(config, root / algo, progress=False, plot=False, log=None).summary"""),
    ("code", """for algo, s in summaries.items():
    print(f"{algo:11s} J={s['J']:7.2f}  c_avg={s['c_avg']:.4f}  c_max={s['c_max']:.4f}  violation rate={s['violation_rate']:.3f}")
png = plot_runs([root / a for a in summaries], root / "comparison.png", title=f"{STEPS} steps per algorithm")
display(Image(filename=str(png)))"""),
    ("md", """The cost of a perfect path is not zero: the true radius is `1 + eps` with `std(eps) = 0.05`,
so even on the nominal circle `E|eps|` is about 0.04 per step. The difference between the two
methods is in the floor violations: ATACOM follows the noisy measurement onto the floor;
ROSCOM keeps the CVaR margin."""),
]


AIR_HOCKEY = [
    ("md", """# 04 · The air-hockey task

A KUKA iiwa with a mallet must hit a puck towards the opponent's goal while the mallet stays
in a band on a table whose height is only known through a noisy sensor (Eq. 31 of the paper).
This notebook lists the task's constraints and their tightened bounds, renders a short
rollout behind the ROSCOM layer, and plots the mallet's height against what the cost charges.
`ROSCOM_NB_STEPS` sets the rollout length."""),
    ("code", """import os
import numpy as np
import matplotlib.pyplot as plt
import roscom_envs  # registers the tasks
from roscom_envs.air_hockey import BAND_CENTER, TABLE_HEIGHT
from roscom_opt.wrappers import make_safe_env

STEPS = int(os.environ.get("ROSCOM_NB_STEPS", "200"))
env = make_safe_env("roscom/AirHockeyHit-v0", method="roscom", risk="cvar", env_kwargs={"render_mode": "rgb_array"})
m = env.layer.manifold
print(f"{m.nq} joints, {m.n_rows} constraint rows, tangent space of dimension {env.layer.action_dim}")
for name, (lo, hi) in m.bounds.items():
    print(f"  {name:28s} [{lo:+.5f}, {hi:+.5f}]")"""),
    ("md", "## A rollout with random tangent-space actions"),
    ("code", """# What the layer holds: the mallet's bottom above the *nominal* table, which ROSCOM feeds it,
# kept in the tightened band. What the cost charges (Eq. 31): the bottom below the *true*
# surface, nominal + eps with a fresh eps every step.
values = m.functions["constraint_values"]
row = m.constraint_set.names.index("mallet_height")
obs, info = env.reset(seed=0)
env.action_space.seed(0)
frames, above_nominal, above_true, costs = [], [], [], []
for t in range(STEPS):
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    q, puck = obs[:7], obs[14:18]
    above_nominal.append(float(np.array(values(q, puck, [TABLE_HEIGHT]))[row, 0]) + BAND_CENTER)
    above_true.append(info["constraints"]["mallet_height"] + BAND_CENTER)  # evaluated at the true surface
    costs.append(info["cost"])
    if t % max(STEPS // 4, 1) == 0:
        frames.append(env.render())
    if terminated or truncated:
        break
fig, axes = plt.subplots(1, len(frames), figsize=(4 * len(frames), 3))
for ax, frame in zip(np.atleast_1d(axes), frames):
    ax.imshow(frame); ax.axis("off")
costs, above_true = np.array(costs), np.array(above_true)
charged = int(np.count_nonzero(costs > 0))
print(f"{charged} of {costs.size} steps charged a cost (total {costs.sum():.3g}); the closest the mallet's "
      f"bottom came to the true surface: {1e3 * above_true.min():+.2f} mm")"""),
    ("md", """A cost of 0 means no step had the mallet below the true table (nor an elbow or wrist too low,
nor the mallet off the playing surface). The orange trace is what the cost measures: it is charged
only below the red line (above the dotted line is not charged: the band's upper side is the task's,
not safety's). The blue trace is what the layer controls: it is held mostly inside the green band,
and brought back by the layer's error correction where it leaves it. The green band is the puck-high
band (0 to the dotted line) shrunk by the CVaR margin of the table's noise, so that the orange trace,
the blue one minus a fresh noise draw, rarely crosses zero."""),
    ("code", """lo, hi = m.bounds["mallet_height"]
steps = np.arange(len(above_true))
fig, (ax, ax_cost) = plt.subplots(2, 1, figsize=(10, 4.5), sharex=True, height_ratios=(3, 1))
ax.axhspan(1e3 * (lo + BAND_CENTER), 1e3 * (hi + BAND_CENTER), color="g", alpha=0.2,
           label="tightened band the layer holds")
ax.plot(steps, 1e3 * np.array(above_nominal), lw=0.9, label="above the nominal table (the layer's view)")
ax.plot(steps, 1e3 * above_true, lw=0.9, label="above the true surface (what the cost measures)")
ax.axhline(0.0, color="r", lw=1.0, label="true surface: below it, Eq. 31 charges the depth")
ax.axhline(1e3 * 2 * BAND_CENTER, color="k", lw=0.8, ls=":", label="top of the puck (band's upper edge)")
ax.set_ylabel("mallet bottom height (mm)"); ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
ax_cost.plot(steps, costs, color="C1", lw=0.9)
ax_cost.set_ylabel("cost"); ax_cost.set_xlabel("step")
fig.tight_layout()
env.close()"""),
]


def write(name, cells):
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in cells]
    for i, cell in enumerate(nb.cells):
        cell.id = f"{name[:2]}-{i:02d}"  # fixed ids: rebuilding changes only the cells that changed
    nbf.write(nb, HERE / name)


if __name__ == "__main__":
    write("01_safety_bounds.ipynb", SAFETY_BOUNDS)
    write("02_define_your_constraint.ipynb", DEFINE_CONSTRAINT)
    write("03_train_circle.ipynb", TRAIN_CIRCLE)
    write("04_air_hockey.ipynb", AIR_HOCKEY)
