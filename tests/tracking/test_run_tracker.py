"""run_tracker: frames are streamed (one held at a time), bad streams are refused in one line, the
trackers' diagnostics are collected; the shared frame shell predicts when a frame is missing."""

import jax
import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.filters.base import TrackerShell, TrackEstimate, TrackStep, run_tracker


class _Recorder:
    """A tracker that logs its calls; the estimate of a frame is the frame's number."""

    def __init__(self, log):
        self.log = log

    def _est(self, obs):
        v = -1.0 if obs is None else float(obs)
        return TrackEstimate(np.full(3, v), np.asarray(0.0), np.zeros(3))

    def init(self, key, obs, start):
        self.log.append(("init", obs))
        return TrackStep(0, self._est(obs), ("info", obs))

    def step(self, key, state, obs):
        self.log.append(("step", obs))
        return TrackStep(state + 1, self._est(obs), None if obs is None else ("info", obs))


def _frames(log, values):
    for v in values:
        log.append(("read", v))
        yield v


def test_frames_are_read_one_at_a_time():
    log = []
    res = run_tracker(_Recorder(log), _frames(log, [0, 1, None, 3]), jax.random.PRNGKey(0))
    # each frame is read just before the tracker uses it, never ahead
    assert log == [
        ("read", 0),
        ("init", 0),
        ("read", 1),
        ("step", 1),
        ("read", None),
        ("step", None),
        ("read", 3),
        ("step", 3),
    ]
    np.testing.assert_array_equal(res.pose[:, 0], [0, 1, -1, 3])
    np.testing.assert_array_equal(res.observed, [True, True, False, True])
    assert res.info == (("info", 0), ("info", 1), None, ("info", 3))


def test_empty_or_unusable_first_frame_refused():
    with pytest.raises(InputError, match="no frames"):
        run_tracker(_Recorder([]), iter([]), jax.random.PRNGKey(0))
    with pytest.raises(InputError, match="frame 0"):
        run_tracker(_Recorder([]), iter([None, 1]), jax.random.PRNGKey(0))
    # with a start state a missing frame 0 is allowed
    start = TrackEstimate(np.zeros(3), np.asarray(0.0), np.zeros(3))
    res = run_tracker(_Recorder([]), iter([None, 1]), jax.random.PRNGKey(0), start)
    np.testing.assert_array_equal(res.observed, [False, True])


def test_the_shell_predicts_without_a_silhouette_and_updates_with_one():
    calls = []

    def predict(state):
        calls.append("predict")
        return state, TrackEstimate(np.zeros(3), np.asarray(0.0), np.zeros(3))

    def update(key, state, obs):
        calls.append(("update", obs))
        return state + obs, TrackEstimate(np.ones(3), np.asarray(0.0), np.zeros(3)), "info"

    shell = TrackerShell(predict, update)
    key = jax.random.PRNGKey(0)
    held = shell.step(key, 1, None)
    assert isinstance(held, TrackStep) and held.state == 1 and held.info is None
    step = shell.step(key, 1, 2)
    assert isinstance(step, TrackStep) and step.state == 3 and step.info == "info"
    assert calls == ["predict", ("update", 2)]
