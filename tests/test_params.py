"""Saved actors (train.params): the msgpack round trip and the best-actor rule."""

from __future__ import annotations

import numpy as np

from train import params


def _actor(values, runs):
    """A two-leaf actor whose every entry for run r is values[r] (stacked over runs)."""
    v = np.asarray(values, np.float32)
    if runs == 1:
        return {"w": np.full((2, 3), v[0]), "b": np.full((3,), v[0])}
    return {"w": v[:, None, None] * np.ones((runs, 2, 3)), "b": v[:, None] * np.ones((runs, 3))}


def test_keep_best_keeps_each_runs_highest_success_first_reached():
    best, improved = params.keep_best(None, _actor([1, 2, 3], 3), [0.1, 0.5, 0.0], 10, 3)
    assert improved.all() and list(best["step"]) == [10] * 3
    # Run 0 improves, run 1 drops, run 2 ties (keeps its earlier actor and step).
    best, improved = params.keep_best(best, _actor([4, 5, 6], 3), [0.3, 0.2, 0.0], 20, 3)
    assert list(improved) == [True, False, False]
    assert list(best["step"]) == [20, 10, 10]
    np.testing.assert_allclose(best["success"], [0.3, 0.5, 0.0])
    np.testing.assert_allclose(best["actor"]["w"][:, 0, 0], [4, 2, 3])
    np.testing.assert_allclose(best["actor"]["b"][:, 0], [4, 2, 3])


def test_keep_best_of_a_single_run_and_its_file_round_trip(tmp_path):
    best, _ = params.keep_best(None, _actor([1], 1), 0.4, 8, 1)
    best, improved = params.keep_best(best, _actor([2], 1), 0.3, 16, 1)
    assert not improved[0] and best["actor"]["w"][0, 0] == 1
    best, improved = params.keep_best(best, _actor([3], 1), 0.9, 24, 1)
    assert improved[0] and best["actor"]["w"][0, 0] == 3 and best["step"][0] == 24
    path = str(tmp_path / params.BEST)
    params.write_params(path, best)
    back = params.read_params(path)
    assert params.shapes(back["actor"]) == params.shapes(best["actor"])
    np.testing.assert_array_equal(back["actor"]["w"], best["actor"]["w"])
    assert float(back["success"][0]) == 0.9 and not (tmp_path / (params.BEST + ".tmp")).exists()


def test_best_at_resets_the_entries_of_a_trajectory_after_the_checkpoint():
    best = {"step": np.array([8, 24, 16]), "success": np.array([0.2, 0.9, 0.5])}
    best["actor"] = _actor([7, 8, 9], 3)
    at, reset = params.best_at(best, 16)
    assert reset == 1 and list(at["success"]) == [0.2, -np.inf, 0.5]
    again, improved = params.keep_best(at, _actor([1, 2, 3], 3), [0.1, 0.0, 0.5], 24, 3)
    assert list(improved) == [False, True, False] and list(again["step"]) == [8, 24, 16]
    np.testing.assert_allclose(again["actor"]["w"][:, 0, 0], [7, 2, 9])
