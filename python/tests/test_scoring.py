"""`vita` from Python against the `vita` command: the same values, the same errors."""

import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from conftest import ENCODER, ROOT, csv_values, read_png, run_vita, vita_exe


def expert_frames(world):
    import vita

    files = vita.frame_files(world.frames_dir)
    assert len(files) >= 4, world.frames_dir
    return files, np.stack([read_png(f) for f in files])


def write_features(path, image, text):
    from safetensors.numpy import save_file

    save_file({"image_embeds": np.ascontiguousarray(image, np.float32),
               "text_embeds": np.ascontiguousarray(text, np.float32)}, str(path))


@pytest.fixture(scope="module")
def features(world, encoder, tmp_path_factory):
    """The test expert's frames embedded in Python, and the same as a safetensors file."""
    _, frames = expert_frames(world)
    image = encoder.encode_images(frames)
    text = encoder.encode_text(world.expert["task"])
    path = tmp_path_factory.mktemp("features") / "expert.safetensors"
    write_features(path, image, text)
    return image, text, path


def test_values_from_embeddings_equal_vita_score_exactly(world, method, features, vita_module):
    image, text, path = features
    assert image.dtype == np.float32 and image.ndim == 2 and image.shape[1] == len(text)
    want = csv_values(run_vita("score", "--checkpoint", world.checkpoint, "--features", path, "--format", "csv"))
    got = method.score(embeddings=image, text_embedding=text)
    assert got.dtype == np.float64 and got.shape == want.shape
    assert np.array_equal(got, want), np.abs(got - want).max()
    # Other test-time settings too, and a training-free method.
    want = csv_values(run_vita("score", "--checkpoint", world.checkpoint, "--features", path, "--format", "csv",
                               "--mode", "window", "--window", "3", "--inner-lr", "0.05"))
    got = method.score(embeddings=image, text_embedding=text, mode="window", window=3,
                       inner_lr=0.05)
    assert np.array_equal(got, want)
    vlm_cl = vita_module.Method.load("vlm-cl")
    want = csv_values(run_vita("score", "--method", "vlm-cl", "--features", path, "--format", "csv"))
    assert np.array_equal(vlm_cl.score(embeddings=image, text_embedding=text), want)


def test_values_from_images_match_vita_score(world, method):
    task = world.expert["task"]
    _, frames = expert_frames(world)
    want = csv_values(run_vita("score", "--checkpoint", world.checkpoint, "--frames",
                               world.frames_dir, "--task", task, "--encoder", ENCODER,
                               "--format", "csv"))
    got = method.score(frames, task=task)
    assert np.abs(got - want).max() <= 1e-5
    # A list of frames and a uint8 torch tensor are the same frames.
    import torch

    assert np.array_equal(method.score(list(frames), task=task), got)
    assert np.array_equal(method.score(torch.from_numpy(frames), task=task), got)


def test_an_episode_stepped_frame_by_frame_equals_score(world, method, features, encoder):
    image, text, _ = features
    import torch

    whole = method.score(embeddings=image, text_embedding=text)
    episode = method.start_episode(text_embedding=text)
    stepped = [episode.step(embedding=row) for row in image]
    assert np.array_equal(np.array(stepped), whole)
    assert episode.frames == len(image) and episode.last_value == whole[-1]
    episode.reset()
    assert episode.frames == 0 and episode.last_value is None
    again = [episode.step(embedding=torch.from_numpy(row)) for row in image]
    assert np.array_equal(np.array(again), whole)
    # From the frames, embedded one at a time by the method's encoder.
    _, frames = expert_frames(world)
    task = world.expert["task"]
    episode = method.start_episode(task)
    stepped = np.array([episode.step(frame) for frame in frames])
    assert np.abs(stepped - method.score(frames, task=task)).max() <= 1e-5


def test_import_torch_before_or_after_vita_in_one_process(world, features):
    _, _, path = features
    code = """
import sys, numpy as np
first, ckpt, enc = sys.argv[1], sys.argv[2], sys.argv[3]
if first == "torch":
    import torch, vita
else:
    import vita, torch
from safetensors.numpy import load_file
f = load_file(sys.argv[4])
m = vita.Method.load(ckpt, encoder=enc)
a = m.score(embeddings=f["image_embeds"], text_embedding=f["text_embeds"])
b = m.score(embeddings=torch.from_numpy(f["image_embeds"]), text_embedding=torch.from_numpy(f["text_embeds"]))
assert np.array_equal(a, b)
x = torch.ones(3) * 2  # torch still works beside vita's libtorch
assert float(x.sum()) == 6.0
print(a.tolist())
"""
    outs = []
    for first in ("torch", "vita"):
        out = subprocess.run([sys.executable, "-c", code, first, str(world.checkpoint),
                              str(ENCODER), str(path)], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        outs.append(json.loads(out.stdout))
    assert outs[0] == outs[1]


def test_another_torch_is_refused_with_a_message_not_a_crash():
    code = "import torch; torch.__version__ = '2.12.1+cpu'; import vita"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 1, out
    assert "ImportError: vita was built against torch 2.13.0" in out.stderr
    assert "this process has torch 2.12.1+cpu" in out.stderr


def test_the_source_folder_without_a_build_says_how_to_install():
    # Python started in python/ imports the source folder, which has no native module.
    out = subprocess.run([sys.executable, "-c", "import vita"], capture_output=True, text=True,
                         cwd=ROOT / "python")
    assert out.returncode == 1, out
    assert "vita's native module (_vita) is not beside" in out.stderr
    assert "scripts/bootstrap.sh --python" in out.stderr
    assert "Traceback" in out.stderr and "Segmentation" not in out.stderr


def test_the_torch_pin_is_the_one_the_project_installs(vita_module):
    pins = (ROOT / "scripts" / "requirements-torch.txt").read_text()
    assert f"torch=={vita_module.TORCH_VERSION}" in pins
    assert vita_module._vita.TORCH_VERSION.split("+")[0] == vita_module.TORCH_VERSION


def cli_error(*args):
    out = subprocess.run([vita_exe(), *map(str, args)], capture_output=True, text=True)
    assert out.returncode != 0
    return out.stderr


def test_bad_inputs_raise_value_error_with_the_cli_message(world, method, features, tmp_path):
    image, text, _ = features
    # NaN and non-unit embeddings: the message `vita score FILE` prints for that file.
    for name, bad in [("nan", image.copy()), ("long", image * 2.0)]:
        if name == "nan":
            bad[1, 3] = np.nan
        path = tmp_path / f"{name}.safetensors"
        write_features(path, bad, text)
        stderr = cli_error("score", "--checkpoint", world.checkpoint, "--features", path)
        with pytest.raises(ValueError) as err:
            method.score(embeddings=bad, text_embedding=text)
        message = str(err.value)
        assert message.startswith("embeddings: ")
        reason = message[len("embeddings: "):]
        assert reason in stderr, (reason, stderr)
        episode = method.start_episode(text_embedding=text)
        with pytest.raises(ValueError, match="image embedding"):
            episode.step(embedding=bad[1])
        assert episode.frames == 0  # a refused frame leaves the episode as it was
    # The wrong dtype and shape, an empty task.
    _, frames = expert_frames(world)
    with pytest.raises(ValueError, match="frames: expected uint8 RGB frames of H x W x 3, got dtype float32"):
        method.score(frames.astype(np.float32), task="a task")
    with pytest.raises(ValueError, match=r"frames: expected H x W x 3 \(one frame\) or T x H x W x 3"):
        method.score(frames[..., 0], task="a task")
    with pytest.raises(ValueError, match="embeddings: expected float32 embeddings, got dtype float64"):
        method.score(embeddings=image.astype(np.float64), text_embedding=text)
    with pytest.raises(ValueError, match="embeddings: rows of width"):
        method.score(embeddings=image[:, :-1], text_embedding=text)
    stderr = cli_error("score", "--checkpoint", world.checkpoint, "--frames", world.frames_dir,
                       "--task", " ", "--encoder", ENCODER)
    with pytest.raises(ValueError) as err:
        method.score(frames, task=" ")
    assert str(err.value) == "task: must not be empty (give the task's instruction)"
    assert "must not be empty (give the task's instruction)" in stderr
    with pytest.raises(ValueError, match="mode"):
        method.score(embeddings=image, text_embedding=text, mode="sideways")
    with pytest.raises(ValueError, match="exactly one of `frames` and `embeddings`"):
        method.score(task="a task")
    with pytest.raises((OSError, ValueError), match="no-such-encoder"):
        type(method).load(world.checkpoint, encoder=str(world.dir / "no-such-encoder"))


def test_a_checkpoint_with_another_encoder_is_refused(world, vita_module, tmp_path):
    import shutil

    other = tmp_path / "other-encoder"
    shutil.copytree(ENCODER, other)
    config = json.loads((other / "encoder.json").read_text())
    config["name"] = str(config.get("name", "")) + "-changed"
    (other / "encoder.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="another encoder"):
        vita_module.Method.load(world.checkpoint, encoder=str(other))


def test_two_threads_scoring_at_once_give_the_values_of_one_after_the_other(method, features):
    image, text, _ = features
    settings = [dict(), dict(mode="window", window=3), dict(inner_lr=0.05), dict(mode="reset")]
    sequential = [method.score(embeddings=image, text_embedding=text, **s) for s in settings]
    results = {}

    def work(k):
        for repeat in range(5):
            results[(k, repeat)] = method.score(embeddings=image, text_embedding=text,
                                                **settings[k])

    threads = [threading.Thread(target=work, args=(k,)) for k in range(len(settings))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for (k, _), values in results.items():
        assert np.array_equal(values, sequential[k])
