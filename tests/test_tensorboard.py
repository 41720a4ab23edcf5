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


def test_tensorboardx_is_imported_without_torch(tmp_path):
    """A ``torch`` on the path (here a stand-in that records its import) is not imported
    with the writers, and imports as usual afterwards."""
    import subprocess
    import sys

    fake = tmp_path / "site" / "torch"
    fake.mkdir(parents=True)
    marker = tmp_path / "torch-imported"
    (fake / "__init__.py").write_text(
        f"open({str(marker)!r}, 'a').write('imported\\n')\nTensor = type('Tensor', (), {{}})\n"
    )
    script = (
        "import sys\n"
        f"sys.path.insert(0, {str(tmp_path / 'site')!r})\n"
        "import train.tensorboard as tb\n"
        f"log = tb.TensorBoardLog({str(tmp_path / 'run')!r}, ['seed0'])\n"
        "log.write({'step': 1, 'return': 2.0}); log.close()\n"
        "assert 'torch' not in sys.modules\n"
        "import torch\n"  # works afterwards
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
    # Imported once, by the script's own import at the end, not by tensorboardX.
    assert marker.read_text() == "imported\n"
    assert read_scalars(str(tmp_path / "run" / "tb" / "seed0"))["return"] == [(1, 2.0)]
