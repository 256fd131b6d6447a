"""The ``roscom`` command line: train, evaluate, plot, and usage errors."""
import json

import pytest

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_opt.cli import main

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*symmetric and normalized"),
    pytest.mark.filterwarnings("ignore:.*Box observation space m"),
]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("cli") / "run"
    rc = main(["train", "--env", "circle", "--algo", "roscom-ppo", "--seed", "3", "--total-steps", "500",
               "--run-dir", str(run), "--eta", "0.95", "--risk", "var", "--eval-episodes", "1", "--no-progress",
               "--tensorboard"])
    assert rc == 0
    return run


def test_train_writes_the_run_with_the_options(trained):
    config = json.loads((trained / "config.json").read_text())
    assert (config["algo"], config["seed"], config["eta"], config["risk"], config["total_steps"]) == \
        ("roscom-ppo", 3, 0.95, "var", 500)
    assert config["tensorboard"] is True and any((trained / "tensorboard").iterdir())
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["env_steps"] == 500 and summary["episodes"] == 1
    for name in ("model.zip", "metrics.csv", "learning_curve.png"):
        assert (trained / name).is_file()


def test_evaluate_and_plot(trained, tmp_path, capsys):
    assert main(["evaluate", str(trained), "--episodes", "1"]) == 0
    evaluation = json.loads((trained / "evaluation.json").read_text())
    assert evaluation["episodes"] == 1 and "c_avg" in evaluation
    assert "c_avg" in capsys.readouterr().out
    out = tmp_path / "curves.png"
    assert main(["plot", str(trained), str(trained), "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_existing_run_needs_overwrite(trained, capsys):
    args = ["train", "--total-steps", "500", "--run-dir", str(trained), "--no-progress"]
    assert main(args) == 1
    assert "--overwrite" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["train", "--algo", "sac"], "invalid choice: 'sac'"),
    (["train", "--env", "mujoco"], "invalid choice: 'mujoco'"),
    (["train", "--risk", "worst"], "invalid choice"),
    (["train", "--eta", "1.5"], "'eta'"),
    (["train", "--total-steps", "0"], "'total_steps'"),
    (["frobnicate"], "invalid choice"),
])
def test_usage_errors_exit_with_code_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    if "--algo" in argv:
        assert "roscom-ppo" in err and "atacom-ppo" in err  # the choices are listed


def test_bad_config_file_exits_2(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("epochs = 2\nhorizon = 500\n")
    with pytest.raises(SystemExit) as exc:
        main(["train", "--config", str(cfg)])
    assert exc.value.code == 2
    assert "'horizon'" in capsys.readouterr().err


def test_evaluate_missing_run_exits_1(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "nothing")]) == 1
    assert "config.json is missing" in capsys.readouterr().err


def test_verify_command_writes_its_report(tmp_path, capsys):
    # 400 steps with 2 violations cannot certify 0.01: the report is written, and the exit code says so
    assert main(["verify", "--steps", "400", "--policy", "boundary", "--out", str(tmp_path)]) == 1
    captured = capsys.readouterr()
    assert "floor" in captured.out and "upper95" in captured.out
    assert "floor not kept: 95% upper bound" in captured.err
    assert (tmp_path / "verification.json").is_file() and (tmp_path / "verification.png").is_file()


def test_verify_rejects_an_unknown_noise_law(tmp_path):
    assert main(["verify", "--steps", "10", "--noise-law", "cauchy", "--out", str(tmp_path)]) == 2


def test_codegen_command_exports_c_from_a_python_file(tmp_path):
    source = tmp_path / "constraints_def.py"
    source.write_text("import casadi as ca, roscom_opt as ro\n"
                      "q = ca.SX.sym('q', 2)\n"
                      "constraints = ro.ConstraintSet(q)\n"
                      "constraints.add_inequality('floor', -q[1] - 0.5, noise=ro.Gaussian(0, 0.05))\n")
    out = tmp_path / "c"
    assert main(["codegen", str(source), "--out", str(out), "--example", "velocity_map"]) == 0
    assert {"roscom_manifold.c", "roscom_manifold.h", "main.c", "Makefile"} <= {p.name for p in out.iterdir()}
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    assert main(["codegen", str(empty), "--out", str(out)]) == 2
    assert main(["codegen", str(tmp_path / "absent.py")]) == 1


def test_codegen_help_explains_every_option_and_lists_the_functions(capsys):
    """Each argument has help text, and --example's list is exactly the manifold's Functions."""
    import casadi as ca

    import roscom_opt as ro

    with pytest.raises(SystemExit):
        main(["codegen", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for option in ("FILE.py", "--out", "--name", "--eta", "--risk", "--example", "--controller"):
        assert len(text.split(f"{option} ")[-1].split("--")[0]) > 25, f"{option} has no help text"
    q = ca.SX.sym("q", 2)
    cs = ro.ConstraintSet(q)
    cs.add_inequality("floor", -q[1])
    listed = text.split("times it, one of ")[1].split(" ")
    assert {name.strip(",") for name in listed} == set(cs.tighten().functions)
