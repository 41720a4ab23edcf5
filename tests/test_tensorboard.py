"""TensorBoard event files: one folder per vmapped run, each run's own values."""

from __future__ import annotations

from train.tensorboard import TensorBoardLog, read_scalars, run_names


def test_each_run_gets_its_own_values(tmp_path):
    names = run_names(2, 4, "k", [5.0, 5.0, 30.0, 30.0])
    assert names == ["k=5_seed0", "k=5_seed1", "k=30_seed0", "k=30_seed1"]
    assert run_names(3, 3, None) == ["seed0", "seed1", "seed2"]
    log = TensorBoardLog(str(tmp_path), names)
    log.write({"step": 8, "return": [1.0, 2.0, 3.0, 4.0], "wall_time": 1.5, "stopped_by": "x"})
    log.write({"step": 16, "return": [5.0, 6.0, 7.0, float("nan")], "wall_time": 2.5})
    log.close()
    for i, name in enumerate(names):
        s = read_scalars(str(tmp_path / "tb" / name))
        expected = [(8, 1.0 + i)] + ([] if i == 3 else [(16, 5.0 + i)])
        assert s["return"] == expected  # float32-exact values
        assert s["wall_time"] == [(8, 1.5), (16, 2.5)]
        assert "stopped_by" not in s and "step" not in s
