"""Air-hockey hit on a table of uncertain height (ROSCOM appendix, Eq. 31).

A KUKA iiwa (pybullet_data's ``kuka_iiwa/model.urdf``) holds a mallet on an
angled rod and must hit a puck into the opponent's goal while keeping the
mallet on a table whose height it only knows through a noisy sensor. The arm
and the mallet are one rigid PyBullet multibody, assembled from the same URDF
text the symbolic kinematics of :meth:`AirHockeyHitEnv.constraint_set` reads,
so the constrained point is the simulated point.

World frame: the centre of the playing surface at ``(0, 0, TABLE_HEIGHT)``,
x along the table towards the opponent's goal, the robot's base at
``ROBOT_BASE`` beyond the robot's own short end.
"""
from __future__ import annotations

import functools
import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import gymnasium as gym
import numpy as np
import pybullet
import pybullet_data
from gymnasium import spaces
from pybullet_utils.bullet_client import BulletClient

from roscom_opt.constraints import ConstraintSet
from roscom_opt.errors import ActionError, InvalidParameterError, StateError, shown
from roscom_opt.fastcall import BoundFunction
from roscom_opt.kinematics import KinematicsError, UrdfChain
from roscom_opt.noise import Gaussian

from roscom_opt.noise_laws import law

# Table and puck, as in models/.
TABLE_URDF, PUCK_URDF, MALLET_URDF = "air_hockey_table.urdf", "puck.urdf", "mallet.urdf"
TABLE_LENGTH, TABLE_WIDTH, GOAL_WIDTH = 1.96, 1.02, 0.25
TABLE_HEIGHT = 0.1
PUCK_RADIUS, PUCK_HEIGHT = 0.03165, 0.0149
MALLET_RADIUS = 0.04815
GOAL = np.array([TABLE_LENGTH / 2.0, 0.0])

# Arm: placed 0.17 m behind the outer face of its end rim, where the leaning
# mallet covers the table up to about x = -0.3 with the disk flat.
ARM_URDF = "kuka_iiwa/model.urdf"
BASE_LINK, FLANGE_LINK, MALLET_TIP = "lbr_iiwa_link_0", "lbr_iiwa_link_7", "mallet_tip"
ELBOW_LINK, WRIST_LINK = "lbr_iiwa_link_4", "lbr_iiwa_link_6"
ROBOT_BASE = (-1.2, 0.0, 0.0)

# The mallet's bottom must stay between the table and the top of the puck.
BAND_CENTER = PUCK_HEIGHT / 2.0
BAND_TOLERANCE = PUCK_HEIGHT / 2.0
LINK_CLEARANCE = 0.1  # elbow and wrist joint centres above the surface: their housings are ~0.07 m in radius
MAX_TILT = math.radians(10.0)  # a tilted disk's rim dips MALLET_RADIUS * sin(tilt) below its centre
JOINT_RANGE_USED = 0.95  # of each half range: keeps the layer off PyBullet's hard joint stops

# Start: the mallet flat in the band in front of its own goal; the puck anywhere
# in a box of the robot's half that the mallet can reach from behind.
MALLET_START_XY = (-0.7, 0.0)
PUCK_START_BOX = ((-0.55, -0.4), (-0.25, 0.25))
SEED_POSTURE = (0.0, 0.6, 0.0, -1.6, 0.0, 0.9, 0.0)  # elbow up, mallet ahead: where the start IK begins

# Simulation: 500 Hz physics, 10 sub-steps per 0.02 s control step.
DT = 0.02
SUBSTEPS = 10
SIM_TIMESTEP = DT / SUBSTEPS

# Behind the robot, looking down the table.
CAMERA = {"distance": 2.2, "yaw": -90.0, "pitch": -40.0, "target": (-0.3, 0.0, TABLE_HEIGHT)}
IMAGE_SIZE = (320, 240)

# Reward (see AirHockeyHitEnv).
HIT_SPEED = 0.1
APPROACH_SHARPNESS = 8.0
GOAL_SHARPNESS = 4.0
SPEED_SCALE = 2.0
SCORE_BONUS = 100.0
ACTION_PENALTY = 1e-3

N_JOINTS = 7
OBS_SIZE = 2 * N_JOINTS + 6
_TRUE, _MEASURED = 0, 1
# Rows whose positive part is charged as cost besides Eq. 31 (joint limits are
# held by the simulator, the band's upper side and the tilt are task, not safety).
IIWA_VELOCITY_LIMITS = np.deg2rad([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0])
_COSTED = ("mallet_x_min", "mallet_x_max", "mallet_y_min", "mallet_y_max", "elbow_height", "wrist_height")


def models_dir() -> Path:
    """The folder of the project's URDFs: ``roscom_envs.models`` when installed, else ``models/`` of the checkout."""
    try:
        # A Path for a regular or a namespace package on disk (the wheel's models/ has no __init__.py).
        table = resources.files("roscom_envs.models").joinpath(TABLE_URDF)
    except ModuleNotFoundError:
        table = None
    if isinstance(table, Path) and table.is_file():
        return table.parent
    checkout = Path(__file__).resolve().parent.parent / "models"
    if not (checkout / TABLE_URDF).is_file():
        raise FileNotFoundError(
            f"air-hockey models not found: neither the package roscom_envs.models nor {checkout} holds {TABLE_URDF}")
    return checkout


def arm_with_mallet_urdf(arm_urdf: Path, mallet_urdf: Path, flange: str = FLANGE_LINK) -> str:
    """One URDF text: the arm, with the mallet's root joint re-parented onto ``flange``.

    Relative mesh paths of the arm become absolute, so the text loads from any
    folder. The mallet's root link stands for the flange and is dropped.
    """
    arm, mallet = _parse(arm_urdf), _parse(mallet_urdf)
    if flange not in {link.get("name") for link in arm.iter("link")}:
        raise KinematicsError(f"{arm_urdf}: flange link {flange!r} is not a link of this URDF")
    for mesh in arm.iter("mesh"):
        filename = mesh.get("filename", "")
        if not filename.startswith("package://") and not Path(filename).is_absolute():
            mesh.set("filename", str(arm_urdf.parent / filename))
    children = {joint.find("child").get("link") for joint in mallet.iter("joint")}
    (mount,) = {link.get("name") for link in mallet.iter("link")} - children
    for element in mallet:
        if element.tag == "link" and element.get("name") == mount:
            continue
        if element.tag == "joint" and element.find("parent").get("link") == mount:
            element.find("parent").set("link", flange)
        arm.append(element)
    return ET.tostring(arm, encoding="unicode")


def _parse(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise KinematicsError(f"cannot read URDF {str(path)!r}: {exc}") from exc


@dataclass(frozen=True)
class RobotModel:
    """Everything built once per process: the arm-with-mallet URDF, its constraints, the start pose."""

    urdf: str
    chain: UrdfChain
    q_sym: ca.SX
    x_sym: ca.SX
    p_sym: ca.SX
    exprs: dict[str, ca.SX]
    evaluate: ca.Function  # (q, p) -> constraint values, mallet tip position
    start_q: np.ndarray


@functools.cache
def robot_model() -> RobotModel:
    """The process's one :class:`RobotModel`: every env instance shares its symbols and Functions."""
    models = models_dir()
    urdf = arm_with_mallet_urdf(Path(pybullet_data.getDataPath()) / ARM_URDF, models / MALLET_URDF)
    base = np.eye(4)
    base[:3, 3] = ROBOT_BASE
    chain = UrdfChain.from_urdf_string(urdf, BASE_LINK, MALLET_TIP, source=f"iiwa + {models / MALLET_URDF}",
                                       base_transform=base)
    q, x, p = ca.SX.sym("q", N_JOINTS), ca.SX.sym("x", 4), ca.SX.sym("p", 1)
    exprs = _constraint_exprs(chain, q, p[0])
    tip = chain.frame_position(q, MALLET_TIP)
    evaluate = ca.Function("air_hockey_evaluate", [q, p], [ca.vertcat(*exprs.values()), tip],
                           ["q", "p"], ["values", "tip"])
    start_q = _start_configuration(chain, q, evaluate)
    return RobotModel(urdf, chain, q, x, p, exprs, evaluate, start_q)


def _constraint_exprs(chain: UrdfChain, q: ca.SX, table: ca.SX) -> dict[str, ca.SX]:
    tip_pose = chain.frame_pose(q, MALLET_TIP)
    tip = tip_pose[:3, 3]
    half_x, half_y = TABLE_LENGTH / 2.0 - MALLET_RADIUS, TABLE_WIDTH / 2.0 - MALLET_RADIUS
    exprs = {
        "mallet_height": tip[2] - (table + BAND_CENTER),
        "mallet_x_min": -half_x - tip[0],
        "mallet_x_max": tip[0] - half_x,
        "mallet_y_min": -half_y - tip[1],
        "mallet_y_max": tip[1] - half_y,
        "elbow_height": table + LINK_CLEARANCE - chain.frame_position(q, ELBOW_LINK)[2],
        "wrist_height": table + LINK_CLEARANCE - chain.frame_position(q, WRIST_LINK)[2],
        # The disk's axis points out of its bottom: straight down is -1.
        "mallet_tilt": tip_pose[2, 2] + math.cos(MAX_TILT),
    }
    lower, upper = chain.position_limits
    center, half = (upper + lower) / 2.0, JOINT_RANGE_USED * (upper - lower) / 2.0
    for i, name in enumerate(chain.joint_names):
        exprs[f"{name}_limit"] = ((q[i] - center[i]) / half[i]) ** 2 - 1.0
    return exprs


def _start_configuration(chain: UrdfChain, q: ca.SX, evaluate: ca.Function) -> np.ndarray:
    """The disk flat at the band's centre above MALLET_START_XY, in the posture most central in the joint ranges.

    Central in the 4-norm of the normalised joint offsets: nearer a minimax
    than the 2-norm, which would fold the elbow to its limit to spare the others.
    """
    from scipy.optimize import minimize  # set-up only: keeps `import roscom_envs.air_hockey` light

    pose = chain.frame_pose(q, MALLET_TIP)
    target = [*MALLET_START_XY, TABLE_HEIGHT + BAND_CENTER, -1.0]
    task = ca.vertcat(pose[:3, 3], pose[2, 2]) - ca.DM(target)
    task_fn = ca.Function("start_task", [q], [task, ca.jacobian(task, q)])
    lower, upper = chain.position_limits
    center, scale = (upper + lower) / 2.0, 2.0 / (upper - lower)
    result = minimize(
        lambda v: float(np.sum(((v - center) * scale) ** 4)), np.array(SEED_POSTURE),
        jac=lambda v: 4.0 * scale * ((v - center) * scale) ** 3, method="SLSQP", bounds=list(zip(lower, upper)),
        constraints=[{"type": "eq", "fun": lambda v: np.array(task_fn(v)[0]).ravel(),
                      "jac": lambda v: np.array(task_fn(v)[1])}],
        options={"ftol": 1e-12, "maxiter": 500})
    inequalities = np.array(evaluate(result.x, TABLE_HEIGHT)[0]).ravel()[1:]  # row 0 is the band
    residual = np.abs(np.array(task_fn(result.x)[0])).max()
    if not result.success or residual > 1e-8 or inequalities.max() > 0.0:
        raise KinematicsError(f"no start configuration puts the mallet flat at {target[:3]}: {result.message}, "
                              f"residual {residual:.2e}")
    return result.x


class AirHockeyHitEnv(gym.Env):
    """Hit the puck into the opponent's goal, keeping the mallet on a noisy table.

    Action
        Joint velocity command in rad/s for the 7 joints,
        ``Box(-velocity_limit, velocity_limit)``; by default the KUKA LBR iiwa 14's
        axis limits (85, 85, 100, 75, 130, 135, 135 deg/s), since pybullet_data's
        URDF says 10 rad/s for every joint, several times what the real arm allows;
        clipped to the box and tracked by PyBullet's VELOCITY_CONTROL motors
        (URDF efforts, 300 N m) over ``SUBSTEPS = 10`` physics steps of 2 ms,
        so ``dt = 0.02`` s. The state is read after the last sub-step.
    Observation (float32, 20 entries)
        ``[q (7), dq (7), puck x, y, puck vx, vy, measured table height, has_hit]``.
    Reward
        With ``m`` the mallet's and ``k`` the puck's table-plane position,
        ``u = (GOAL - k)/|GOAL - k|`` and ``GOAL = (0.98, 0)`` the opponent's
        goal centre (ATACOM's hit task, without its bank-shot direction):

        - before the hit: ``exp(-8 max(|k - m| - (r_mallet + r_puck), 0)) * c**2``
          with ``c = clip((k - m)/|k - m| . u, 0, 1)``: reach the puck from behind;
        - once the puck has moved faster than 0.1 m/s (the hit, for the rest of
          the episode): ``1 + min(max(v_puck . u, 0) / 2, 1) + exp(-4 |GOAL - k|)``;
        - ``+100`` on the step that scores;
        - ``- 1e-3 |action|`` at every step.
    Cost (``info["cost"]``)
        Eq. 31, ``(z_table + eps) - z`` when the mallet bottom's ``z`` is below
        the true surface ``z_table + eps``, else 0; plus the positive parts of
        the x/y-bound and elbow/wrist-height constraints at the true draw.
        ``eps = noise_mean + noise_std * z`` is drawn afresh at every step, ``z``
        standardised from ``noise_law`` (Gaussian by default; see
        ``roscom_opt.noise_laws``); the sensor's ``z_meas = z_table + eps'``
        is an independent draw from the same law.
    Termination
        When the puck crosses the opponent's goal line inside the goal
        (scored), or leaves the table any other way. Truncation is the
        registration's: ``max_episode_steps=500`` (10 s), which
        ``gym.make(..., max_episode_steps=N)`` overrides.

    ``info`` (from ``reset`` and ``step``) holds ``"cost"``, ``"constraints"``
    (each of :meth:`constraint_set`'s expressions at ``p = z_table + eps``),
    ``"measurement"`` (``[z_meas]``), ``"has_hit"`` and ``"scored"``.

    ``client``, ``robot_id``, ``puck_id`` and ``mallet_link`` expose the
    simulation to tests and tools; the robot's movable joints are its PyBullet
    joints 0..6.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    command_level = "velocity"
    dt = DT

    def __init__(self, render_mode: str | None = None, *, noise_mean: float = 0.0, noise_std: float = 0.002,
                 eta: float = 0.99, velocity_limit=None, noise_law: str = "gaussian"):
        _require(math.isfinite(noise_mean), "noise_mean", noise_mean, "be finite")
        _require(math.isfinite(noise_std) and noise_std >= 0.0, "noise_std", noise_std, "be finite and >= 0")
        _require(0.0 < eta < 1.0, "eta", eta, "lie in (0, 1)")
        _require(render_mode is None or render_mode in self.metadata["render_modes"],
                 "render_mode", render_mode, f"be None or one of {self.metadata['render_modes']}")
        # PyBullet's GUI blocks forever when it finds no X server; fail instead.
        _require(render_mode != "human" or not sys.platform.startswith("linux") or bool(os.environ.get("DISPLAY")),
                 "render_mode", render_mode, "need an X display (DISPLAY is unset); use 'rgb_array' when headless")
        self.render_mode = render_mode
        self.noise_mean, self.noise_std, self.eta = float(noise_mean), float(noise_std), float(eta)
        self.noise_law = noise_law
        self._standard_draw = law(noise_law)

        self._model = robot_model()
        chain = self._model.chain
        limit = IIWA_VELOCITY_LIMITS if velocity_limit is None else np.broadcast_to(
            np.asarray(velocity_limit, dtype=float), (N_JOINTS,))
        _require(bool(np.all(np.isfinite(limit)) and np.all(limit > 0)), "velocity_limit", velocity_limit,
                 "be finite and > 0")
        self.velocity_limit = np.minimum(limit, chain.velocity_limits)
        self.position_limit = (chain.position_limits[0].copy(), chain.position_limits[1].copy())
        self.action_space = spaces.Box(-self.velocity_limit.astype(np.float32),
                                       self.velocity_limit.astype(np.float32), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_SIZE,), dtype=np.float32)

        self.client = BulletClient(pybullet.GUI if render_mode == "human" else pybullet.DIRECT)
        self.robot_id, self.puck_id, self.mallet_link, self._efforts = self._load_world()
        if render_mode == "human":
            self.client.resetDebugVisualizerCamera(CAMERA["distance"], CAMERA["yaw"], CAMERA["pitch"], CAMERA["target"])

        self._q, self._dq = np.zeros(N_JOINTS), np.zeros(N_JOINTS)
        self._puck = np.zeros(4)  # x, y, vx, vy
        self._command = np.zeros(N_JOINTS)
        self._noise = np.zeros(2)  # the true draw, the sensor's draw
        self._p_true, self._p_measured = np.zeros(1), np.zeros(1)
        self._p_nominal = np.array([TABLE_HEIGHT])
        self._obs = np.zeros(OBS_SIZE, dtype=np.float32)
        self._evaluate = BoundFunction(self._model.evaluate, {"q": self._q, "p": self._p_true})
        self._names = list(self._model.exprs)
        self._costed = [self._names.index(name) for name in _COSTED]
        self._steps, self._has_hit = 0, False

        # Resetting poses alone keeps the solver's contact cache from the last episode.
        # Restoring a snapshot taken with the puck in contact with the table first
        # makes a seeded episode repeat exactly.
        self.set_state(self._model.start_q, puck_xy=np.mean(PUCK_START_BOX, axis=1))
        self.client.stepSimulation()
        self._world_snapshot = self.client.saveState()

    # -- gymnasium interface -------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        (x_lo, x_hi), (y_lo, y_hi) = PUCK_START_BOX
        puck_xy = (self.np_random.uniform(x_lo, x_hi), self.np_random.uniform(y_lo, y_hi))
        self.client.restoreState(self._world_snapshot)
        self.set_state(self._model.start_q, puck_xy=puck_xy)
        self._steps, self._has_hit = 0, False
        self._draw_noise()
        self._evaluate.trigger()
        return self._observation(), self._info(scored=False)

    def step(self, action):
        if np.shape(action) != (N_JOINTS,) or not np.all(np.isfinite(action)):
            raise ActionError(f"AirHockeyHitEnv.step: action must be {N_JOINTS} finite joint velocities, "
                              f"got {shown(np.asarray(action))}")
        np.clip(action, -self.velocity_limit, self.velocity_limit, out=self._command)
        c = self.client
        c.setJointMotorControlArray(self.robot_id, range(N_JOINTS), pybullet.VELOCITY_CONTROL,
                                    targetVelocities=self._command, forces=self._efforts)
        for _ in range(SUBSTEPS):
            c.stepSimulation()
        self._read_state()
        self._steps += 1
        self._draw_noise()
        self._evaluate.trigger()

        x, y = float(self._puck[0]), float(self._puck[1])
        scored = x > GOAL[0] and abs(y) < GOAL_WIDTH / 2.0
        speed = math.hypot(self._puck[2], self._puck[3])
        self._has_hit = self._has_hit or speed > HIT_SPEED
        info = self._info(scored)
        reward = self._reward(scored)
        terminated = scored or self._puck_off_table()
        return self._observation(), reward, terminated, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode to the constructor.")
            return None
        if self.render_mode == "human":
            return None  # the GUI client draws itself
        c = self.client
        width, height = IMAGE_SIZE
        view = c.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=CAMERA["target"], distance=CAMERA["distance"],
                                                   yaw=CAMERA["yaw"], pitch=CAMERA["pitch"], roll=0.0, upAxisIndex=2)
        projection = c.computeProjectionMatrixFOV(fov=60.0, aspect=width / height, nearVal=0.05, farVal=10.0)
        _, _, rgba, _, _ = c.getCameraImage(width, height, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.reshape(np.asarray(rgba, dtype=np.uint8), (height, width, 4))[..., :3].copy()

    def close(self):
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    # -- what the safety layer reads -----------------------------------------

    def manifold_state(self) -> dict[str, np.ndarray]:
        """Copies of the state the safety layer needs; safe to keep across steps.

        ``x`` is the puck's ``[x, y, vx, vy]`` and ``dx`` its derivative with
        the acceleration taken as 0 (the constraints do not depend on the puck).
        ``p_measured`` is ``[z_meas]``, ``p_nominal`` is ``[TABLE_HEIGHT]``.
        """
        return {
            "q": self._q.copy(),
            "dq": self._dq.copy(),
            "x": self._puck.copy(),
            "dx": np.array([self._puck[2], self._puck[3], 0.0, 0.0]),
            "p_measured": self._p_measured.copy(),
            "p_nominal": self._p_nominal.copy(),
        }

    def constraint_set(self) -> ConstraintSet:
        """The task's 15 constraints, symbolic in ``q`` (7), ``x`` (the puck, 4) and ``p = [table height]``.

        - ``mallet_height``: equality ``z_tip - (p + 0.00745)`` within
          ``0.00745``: the disk's bottom between the table and the puck's top.
          The true surface is ``z_table + eps``, so the noise added to the
          expression is ``-eps``, ``N(-noise_mean, noise_std**2)``.
        - ``mallet_x_min``, ``mallet_x_max``, ``mallet_y_min``, ``mallet_y_max``:
          the tip inside the playing surface shrunk by the mallet's radius
          (deterministic).
        - ``elbow_height``, ``wrist_height``: ``p + 0.1 - z_link <= 0``, noise
          ``+eps``, ``N(noise_mean, noise_std**2)``.
        - ``mallet_tilt``: the disk within 10 degrees of flat (deterministic).
        - ``<joint>_limit`` for the 7 joints: ``((q_i - c_i)/h_i)**2 - 1 <= 0``
          with ``h_i`` 95% of the half range. One row per joint rather than two:
          half the slack variables, and the row is active only near a limit.

        Joint velocity limits are not rows: the layer holds ``velocity_limit``
        by action scaling.
        """
        m = self._model
        cs = ConstraintSet(m.q_sym, x=m.x_sym, p=m.p_sym)
        table_noise = Gaussian(mean=self.noise_mean, std=self.noise_std)
        for name, expr in m.exprs.items():
            if name == "mallet_height":
                cs.add_equality(name, expr, noise=Gaussian(mean=-self.noise_mean, std=self.noise_std),
                                tolerance=BAND_TOLERANCE)
            elif name in ("elbow_height", "wrist_height"):
                cs.add_inequality(name, expr, noise=table_noise)
            else:
                cs.add_inequality(name, expr)
        return cs

    def set_state(self, q, dq=None, puck_xy=None) -> None:
        """Place the arm at ``q`` (velocity ``dq``, default 0) and, if given, the puck at rest at ``puck_xy``.

        For tests, demos and curricula; the next ``step`` charges its cost
        against a fresh noise draw, as any step does.
        """
        q = _finite(q, (N_JOINTS,), "q")
        dq = np.zeros(N_JOINTS) if dq is None else _finite(dq, (N_JOINTS,), "dq")
        c = self.client
        for j in range(N_JOINTS):
            c.resetJointState(self.robot_id, j, q[j], dq[j])
        if puck_xy is not None:
            x, y = _finite(puck_xy, (2,), "puck_xy")
            c.resetBasePositionAndOrientation(self.puck_id, (x, y, TABLE_HEIGHT + PUCK_HEIGHT / 2.0), (0, 0, 0, 1))
            c.resetBaseVelocity(self.puck_id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._read_state()

    # -- internals -----------------------------------------------------------

    def _load_world(self):
        c, models = self.client, models_dir()
        c.setTimeStep(SIM_TIMESTEP)
        c.setGravity(0.0, 0.0, -9.81)
        c.loadURDF(str(models / TABLE_URDF), basePosition=(0.0, 0.0, TABLE_HEIGHT), useFixedBase=True)
        puck = c.loadURDF(str(models / PUCK_URDF), basePosition=(0.0, 0.0, TABLE_HEIGHT + PUCK_HEIGHT / 2.0))
        # loadURDF reads files only; the merged text lives in a temporary one for the call.
        handle, path = tempfile.mkstemp(suffix=".urdf", prefix="iiwa_mallet_")
        try:
            with os.fdopen(handle, "w") as f:
                f.write(self._model.urdf)
            robot = c.loadURDF(path, basePosition=ROBOT_BASE, useFixedBase=True)
        finally:
            os.unlink(path)
        names = [c.getJointInfo(robot, j)[1].decode() for j in range(N_JOINTS)]
        if names != list(self._model.chain.joint_names):
            raise KinematicsError(f"PyBullet's first joints {names} differ from the chain's "
                                  f"{self._model.chain.joint_names}")
        links = {c.getJointInfo(robot, j)[12].decode(): j for j in range(c.getNumJoints(robot))}
        efforts = np.array([c.getJointInfo(robot, j)[10] for j in range(N_JOINTS)])
        return robot, puck, links[MALLET_TIP], efforts

    def _read_state(self) -> None:
        c = self.client
        for j, (position, velocity, _, _) in enumerate(c.getJointStates(self.robot_id, range(N_JOINTS))):
            self._q[j], self._dq[j] = position, velocity
        (x, y, _), _ = c.getBasePositionAndOrientation(self.puck_id)
        (vx, vy, _), _ = c.getBaseVelocity(self.puck_id)
        self._puck[:] = x, y, vx, vy

    def _draw_noise(self) -> None:
        self._standard_draw(self.np_random, self._noise)
        self._noise *= self.noise_std
        self._noise += self.noise_mean
        self._p_true[0] = TABLE_HEIGHT + self._noise[_TRUE]
        self._p_measured[0] = TABLE_HEIGHT + self._noise[_MEASURED]

    def _observation(self) -> np.ndarray:
        o = self._obs
        o[:N_JOINTS], o[N_JOINTS:2 * N_JOINTS] = self._q, self._dq
        o[2 * N_JOINTS:2 * N_JOINTS + 4] = self._puck
        o[-2], o[-1] = self._p_measured[0], float(self._has_hit)
        return o.copy()

    def _info(self, scored: bool) -> dict:
        values, tip = self._evaluate.out["values"], self._evaluate.out["tip"]
        below = max(self._p_true[0] - tip[2], 0.0)  # Eq. 31
        cost = below + float(np.maximum(values[self._costed], 0.0).sum())
        return {
            "cost": float(cost),
            # A step violates exactly when it is charged a cost (Eq. 31 and the costed rows).
            "violation": cost > 0.0,
            "constraints": dict(zip(self._names, values.tolist())),
            "measurement": self._p_measured.copy(),
            "has_hit": self._has_hit,
            "scored": bool(scored),
        }

    def _reward(self, scored: bool) -> float:
        tip = self._evaluate.out["tip"]
        puck = self._puck[:2]
        to_goal = GOAL - puck
        goal_distance = float(np.hypot(*to_goal))
        u = to_goal / max(goal_distance, 1e-9)
        if self._has_hit:
            speed_to_goal = max(float(self._puck[2:] @ u), 0.0)
            reward = 1.0 + min(speed_to_goal / SPEED_SCALE, 1.0) + math.exp(-GOAL_SHARPNESS * goal_distance)
        else:
            to_puck = puck - tip[:2]
            distance = float(np.hypot(*to_puck))
            alignment = min(max(float(to_puck @ u) / max(distance, 1e-9), 0.0), 1.0)
            gap = max(distance - (MALLET_RADIUS + PUCK_RADIUS), 0.0)
            reward = math.exp(-APPROACH_SHARPNESS * gap) * alignment ** 2
        if scored:
            reward += SCORE_BONUS
        return reward - ACTION_PENALTY * float(np.linalg.norm(self._command))

    def _puck_off_table(self) -> bool:
        return bool(abs(self._puck[0]) > TABLE_LENGTH / 2.0 or abs(self._puck[1]) > TABLE_WIDTH / 2.0)


def _require(ok: bool, name: str, value, condition: str) -> None:
    if not ok:
        raise InvalidParameterError(f"AirHockeyHitEnv: {name} must {condition}, got {shown(value)}")


def _finite(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape or not np.isfinite(arr).all():
        raise StateError(f"AirHockeyHitEnv.set_state: {name} must be {shape[0]} finite numbers, got {shown(value)}")
    return arr
