"""Rollout videos: GIF and MP4 encoding, the checks before any rollout, and `evaluate --video`."""
import sys

import numpy as np
import pytest
from PIL import Image

import roscom_envs  # noqa: F401  (registers the ids)
from roscom_opt.cli import main
from roscom_opt.errors import InvalidParameterError, MissingDependencyError
from roscom_opt.experiments import TrainConfig, train
from roscom_opt.experiments.video import check_video_path, write_video

pytestmark = [pytest.mark.filterwarnings("ignore:.*symmetric and normalized")]

EPISODE = 12  # steps of the evaluation episode filmed below


def frames(n=6, shape=(24, 32, 3)):
    """Distinct frames (a GIF encoder merges identical neighbours): a bar moving right."""
    out = []
    for k in range(n):
        f = np.zeros(shape, dtype=np.uint8)
        f[:, 4 * k:4 * k + 4] = 255
        out.append(f)
    return out


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    config = TrainConfig.for_env("circle", algo="roscom-ppo", seed=2, total_steps=100, n_steps=50, batch_size=50,
                                 ppo_epochs=1, eval_episodes=1, epoch_eval_episodes=0,
                                 env_kwargs={"max_episode_steps": EPISODE})
    return train(config, tmp_path_factory.mktemp("video") / "run", log=None, plot=False, progress=False).run_dir


def test_gif_keeps_every_frame_and_its_size(tmp_path):
    path = write_video(frames(), tmp_path / "a.gif", fps=25)
    with Image.open(path) as gif:
        assert gif.n_frames == 6 and gif.size == (32, 24)
        assert gif.info["duration"] == 40
        gif.seek(3)
        first_bright_column = int(np.argmax(np.asarray(gif.convert("L"))[0] > 128))
    assert first_bright_column == 12


def test_mp4_decodes_to_the_frames_written(tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    path = write_video(frames(8, (32, 48, 3)), tmp_path / "a.mp4", fps=10)
    decoded = [f for f in imageio.get_reader(path, format="FFMPEG")]  # list() would trust its len, inf
    assert len(decoded) == 8 and decoded[0].shape == (32, 48, 3)
    # lossy, but the bar is where it was written
    assert np.asarray(decoded[5])[:, 22, 0].mean() > 200 and np.asarray(decoded[5])[:, 2, 0].mean() < 50


@pytest.mark.parametrize("name", ["a.avi", "a", "a.png"])
def test_unknown_format_is_refused_naming_the_file(tmp_path, name):
    with pytest.raises(InvalidParameterError, match=name):
        check_video_path(tmp_path / name)


def test_bad_frames_are_refused_and_leave_no_file(tmp_path):
    target = tmp_path / "a.gif"
    with pytest.raises(InvalidParameterError, match="no frames"):
        write_video([], target, fps=10)
    with pytest.raises(InvalidParameterError, match="one H x W x 3 shape"):
        write_video([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)], target, fps=10)
    with pytest.raises(InvalidParameterError, match="fps"):
        write_video(frames(), target, fps=0)
    assert list(tmp_path.iterdir()) == []


def test_mp4_without_its_encoder_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(MissingDependencyError, match=r"roscom-opt\[video\]"):
        check_video_path(tmp_path / "a.mp4")


def test_evaluate_films_the_first_evaluation_episode(run, tmp_path, capsys):
    video = tmp_path / "out" / "eval.gif"
    assert main(["evaluate", str(run), "--episodes", "1", "--video", str(video)]) == 0
    assert str(video) in capsys.readouterr().out
    with Image.open(video) as gif:
        assert gif.n_frames == EPISODE + 1  # every state of the episode, the last one included
        gif.seek(0)
        start = np.asarray(gif.convert("RGB"), dtype=float)
        gif.seek(EPISODE)
        end = np.asarray(gif.convert("RGB"), dtype=float)
    assert np.abs(start - end).mean() > 0.0  # the agent moved


def test_evaluate_refuses_a_bad_video_name_before_rolling_out(run, tmp_path, capsys):
    assert main(["evaluate", str(run), "--video", str(tmp_path / "eval.avi")]) == 2
    assert "eval.avi" in capsys.readouterr().err
