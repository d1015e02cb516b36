"""The evaluation's rerun recording: what is logged where on the "step" timeline."""

import numpy as np
import pytest

from gr2jax.eval import report
from gr2jax.sim.task_catalog import TASK_NAMES

INSTRUCTIONS = {t: f"do {t}" for t in TASK_NAMES}


class FakeStream:
    """Stands in for rerun.RecordingStream: keeps (step, entity path) of every log call."""

    def __init__(self, app_id):
        self.step, self.logged = None, []

    def save(self, path):
        pass

    def set_time(self, timeline, sequence):
        assert timeline == "step"
        self.step = sequence

    def log(self, entity, value, static=False):
        self.logged.append((None if static else self.step, entity))

    def flush(self):
        pass


def _recording(steps=4, imagined=True):
    frames = np.zeros((steps, 1, 8, 8, 3), np.uint8)
    rec = {
        "rgb": {"static": frames},
        "task": np.zeros((steps, 1), np.int32),
        "subtask": np.zeros((steps, 1), np.int32),
        "begin": np.eye(steps, 1, dtype=bool),  # the subtask begins at step 0
        "active": np.ones((steps, 1), bool),
        "wait": np.zeros((steps, 1), bool),
        "ok": np.zeros((steps, 1), bool),
        "steps": np.arange(steps)[:, None],
        "done_after": np.zeros((steps, 1), bool),
        "t": np.arange(steps) + 10,
    }
    if imagined:
        rec["imagined"] = {"static": frames + 1}
    return rec


@pytest.fixture
def stream(monkeypatch):
    import rerun

    made = []
    monkeypatch.setattr(
        rerun, "RecordingStream", lambda app_id: made.append(FakeStream(app_id)) or made[-1]
    )
    return made


def test_imagined_frames_are_logged_at_the_step_they_predict(stream, tmp_path):
    report.write_recording(
        tmp_path / "r.rrd",
        _recording(),
        [0],
        [["open_drawer"]],
        INSTRUCTIONS,
        imagined_ahead=3,
    )
    logged = stream[0].logged
    real = [s for s, e in logged if e == "seq_0000/static"]
    imagined = [s for s, e in logged if e == "seq_0000/imagined/static"]
    assert real == [10, 11, 12, 13]
    assert imagined == [13, 14, 15, 16]  # predicted at t, shown beside the real frame t + 3
    # Everything else stays on the step it happened at.
    assert [s for s, e in logged if e == "seq_0000/subtask"] == real
    assert [s for s, e in logged if e == "seq_0000/instruction"] == [10]


def test_a_policy_without_imagined_frames_logs_none(stream, tmp_path):
    report.write_recording(
        tmp_path / "r.rrd",
        _recording(imagined=False),
        [0],
        [["open_drawer"]],
        INSTRUCTIONS,
        imagined_ahead=3,
    )
    assert not [e for _, e in stream[0].logged if "imagined" in e]
    assert len([e for _, e in stream[0].logged if e == "seq_0000/static"]) == 4


def test_the_strip_pairs_each_prediction_with_the_real_frame_it_predicts(tmp_path):
    from PIL import Image

    from gr2jax.train.plots import LABEL_HEIGHT, STRIP_SCALE

    rec = _recording(steps=8)
    rec["rgb"]["static"] = np.arange(8, dtype=np.uint8)[:, None, None, None, None] * np.ones(
        (8, 1, 8, 8, 3), np.uint8
    )
    rec["imagined"] = {"static": rec["rgb"]["static"] + 100}
    png = report.write_strip(tmp_path / "s.png", rec, 0, imagined_ahead=3, rows=3)
    img = np.asarray(Image.open(png))
    t = 8 * STRIP_SCALE
    # predictions made at steps 0..4 (of steps 3..7); rows at made = 0, 2, 4
    for row, made in enumerate((0, 2, 4)):
        y = LABEL_HEIGHT + row * t + t // 2
        assert img[y, 70 + t // 2, 0] == made + 3  # the real frame of the predicted step
        assert img[y, 70 + t + 2 + t // 2, 0] == made + 100  # the prediction made at `made`
    plain = report.write_strip(tmp_path / "p.png", _recording(imagined=False), 0, 3)
    assert np.asarray(Image.open(plain)).shape[1] == 70 + t  # one column: real frames only
