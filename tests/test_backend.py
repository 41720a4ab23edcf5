"""train.backend: which command lines start JAX's backend beside the imports."""

import pytest

from train import backend
from train.backend import early_backend_wanted, start_backend_early

ACC = "accelerator"


@pytest.mark.parametrize(
    "argv",
    [
        ["/venv/bin/nebjax", "train"],
        ["/repo/train/cli.py", "train", "--env", "reacher2d", "--seeds", "8"],
        ["/repo/benchmarks/cli.py", "train", "--recipe", "accelerator", "--out", "runs/a"],
        ["nebjax", "train", "--recipe=thesis", "--quiet"],
    ],
)
def test_a_plain_train_command_on_an_accelerator_starts_early(argv):
    assert early_backend_wanted(argv, {}, ACC)


@pytest.mark.parametrize(
    "argv",
    [
        ["nebjax", "eval", "runs/a"],  # not train
        ["nebjax"],
        ["/usr/bin/pytest", "train"],  # not the command line's process
        ["nebjax", "train", "--deterministic", "true"],
        ["nebjax", "train", "--deterministic=false"],  # any value: the flag is handled first
        ["nebjax", "train", "--determ", "true"],  # a prefix: refused later, not started now
        ["nebjax", "train", "--resume", "runs/a"],
        ["nebjax", "train", "--res", "runs/a"],
        ["nebjax", "train", "--cpu_cores", "all"],
        ["nebjax", "train", "--recipe", "cpu"],
        ["nebjax", "train", "--recipe=cpu"],
        ["nebjax", "train", "--help"],
        ["nebjax", "train", "-h"],
        ["nebjax", "train", "-hh"],
    ],
)
def test_commands_that_must_act_before_the_backend_do_not(argv):
    assert not early_backend_wanted(argv, {}, ACC)


def test_not_on_a_cpu_or_in_a_multi_host_launch():
    assert not early_backend_wanted(["nebjax", "train"], {}, "cpu")
    for key in ("JAX_COORDINATOR_ADDRESS", "SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE"):
        assert not early_backend_wanted(["nebjax", "train"], {key: "1"}, ACC)


def test_a_cpu_process_starts_no_thread(monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert start_backend_early(["nebjax", "train"]) is None


def test_the_thread_is_a_daemon_that_ends_once_the_backend_answers(monkeypatch):
    import jax

    monkeypatch.setattr(backend, "default_recipe_device", lambda: ACC)
    monkeypatch.setattr(backend, "EARLY", {})
    thread = start_backend_early(["nebjax", "train"])
    assert thread is not None and thread.daemon
    thread.join(60)
    assert not thread.is_alive()
    assert jax.devices()[0].platform == "cpu"
    assert backend.EARLY["started"] <= backend.EARLY["ready"]


def test_startup_json_records_when_the_early_backend_was_ready(monkeypatch, tmp_path):
    from train.api import write_startup

    monkeypatch.setattr(backend, "EARLY", {})
    rec = write_startup(str(tmp_path), 100.0, 103.0, {}, 104.0, 5.0)
    assert "backend_ready" not in rec
    monkeypatch.setattr(backend, "EARLY", {"started": 100.5, "ready": 101.25})
    rec = write_startup(str(tmp_path), 100.0, 103.0, {}, 104.0, 5.0)
    assert rec["backend_ready"] == 1.25


def test_the_command_line_starts_it_before_its_heavy_imports():
    import inspect

    import train.cli

    source = inspect.getsource(train.cli)
    assert source.index("start_backend_early()") < source.index("prepare_process()\n")
