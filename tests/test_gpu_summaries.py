"""benchmarks.xla_passes (XLA's timer lines summed per program), benchmarks.target_summary and
benchmarks.reproduce_timing."""
# ruff: noqa: E501  (XLA log lines, verbatim)

from benchmarks.xla_passes import parse

LOG = """\
I1223 16:08:31.100000    11 hlo_pass_pipeline.cc:176] HLO pass: algsimp time: 1.5 s (1500000 us) (cumulative: 1.5 s, max: 1.5 s, #called: 1)
I1223 16:08:31.200000    11 hlo_pass_pipeline.cc:176] HLO pass: algsimp time: 250 ms (250000 us) (cumulative: 1.75 s, max: 1.5 s, #called: 2)
I1223 16:08:31.300000    12 hlo_pass_pipeline.cc:176] HLO pass: fusion time: 7 ms (7000 us) (cumulative: 7 ms, max: 7 ms, #called: 1)
I1223 16:08:31.400000    11 hlo_pass_pipeline.cc:176] HLO pass: dce time: 40 us (40 us) (cumulative: 40 us, max: 40 us, #called: 1)
I1223 16:08:31.500000    11 gpu_compiler.cc:2345] GpuCompiler::RunHloPasses for jit_chunk time: 1.8 s (1800000 us) (cumulative: 1.8 s, max: 1.8 s, #called: 1)
I1223 16:08:31.600000    13 nvptx_compiler.cc:606] NVPTXCompiler::CompileTargetBinary - CompileToPtx for jit_chunk time: 2 min (120000000 us) (cumulative: 2 min, max: 2 min, #called: 1)
I1223 16:08:31.700000    12 gpu_compiler.cc:2345] GpuCompiler::RunHloPasses for jit_init time: 8 ms (8000 us) (cumulative: 1.81 s, max: 1.8 s, #called: 2)
""".splitlines()


def test_passes_summed_per_program_by_thread():
    out = parse(LOG)
    chunk, init = out["jit_chunk"], out["jit_init"]
    assert chunk["phases_s"] == {
        "GpuCompiler::RunHloPasses": 1.8,
        "NVPTXCompiler::CompileTargetBinary - CompileToPtx": 120.0,
    }
    assert chunk["slowest_passes"] == [["algsimp", 1.75, 2], ["dce", 0.0, 1]]
    assert init["slowest_passes"] == [["fusion", 0.007, 1]]


def test_target_summary_reads_each_seed_and_states_its_interval(tmp_path):
    import json

    from benchmarks.target_summary import summarise

    for seed, solved_at in ((0, 50.0), (1, 60.0)):
        rows = [
            {"step": 100, "wall_time": 20.0, "chunk_seconds": 9.0},
            {"step": 200, "wall_time": 21.0, "chunk_seconds": 1.0},
            {
                "step": 300,
                "wall_time": solved_at - 1.5,
                "eval_wall_time": solved_at,
                "chunk_seconds": 1.0,
                "solved_wall_time": [solved_at],
            },
        ]
        (tmp_path / f"target-seed{seed}.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in rows)
        )
    (tmp_path / "target-seed2-startup.json").write_text('{"first_row": 30.0}')
    out = summarise(str(tmp_path), "card", {2: 70.0})
    assert out["seeds"] == [0, 1, 2] and out["solved"] == "3 of 3"
    assert out["median_s"] == 60.0 and out["max_s"] == 70.0
    lo, hi = out["mean_95ci_s"]
    assert lo < 60.0 < hi
    assert out["runs"]["0"]["steps_to_solve"] == 300
    assert out["runs"]["0"]["row_seconds_median"] == 1.0
    assert out["runs"]["0"]["eval_seconds"] == [1.5]
    assert out["runs"]["2"] == {
        "time_to_solve_s": 70.0,
        "source": "printed line",
        "startup": {"first_row": 30.0},
    }


def test_seeds_summary_gives_each_runs_time_and_the_last(tmp_path):
    import json

    from benchmarks.target_summary import seeds_summary

    rows = [
        {"step": 100, "wall_time": 20.0, "chunk_seconds": 9.0},
        {
            "step": 200,
            "wall_time": 30.0,
            "chunk_seconds": 2.0,
            "eval_wall_time": 31.5,
            "eval/success_rate": [0.95, 0.5],
            "solved_wall_time": [31.5, None],
        },
        {
            "step": 300,
            "wall_time": 40.0,
            "chunk_seconds": 2.0,
            "eval_wall_time": 41.5,
            "eval/success_rate": [0.97, 0.8],
            "stopped_by": "max_seconds",
        },
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = seeds_summary(str(tmp_path), "card", "--seeds 2")
    assert out["time_to_solve_s"] == [31.5, None] and out["solved"] == "1 of 2"
    assert out["all_solved_at_s"] is None and out["stopped_by"] == "max_seconds"
    assert out["last_eval_success"] == [0.97, 0.8] and out["eval_seconds_median"] == 1.5
    assert out["first_row_s"] == 20.0 and out["row_seconds_median"] == 2.0


def test_learn_summary_groups_runs_by_swept_value(tmp_path):
    import json

    import pytest

    from benchmarks.target_summary import learn_summary

    rows = [
        {"step": 100, "chunk_seconds": 9.0},
        {"step": 200, "chunk_seconds": 2.0, "eval/success_rate": [0.95, 0.5, 0.1, 0.2]},
        {"step": 300, "chunk_seconds": 2.0, "eval/success_rate": [0.5, 0.9, 0.89, 0.3]},
    ]
    path = tmp_path / "learn-x.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = learn_summary(str(path), 2, "learner.tau=0.05,0.1", card="card")
    assert out["sweep_field"] == "learner.tau" and out["eval_steps"] == [200, 300]
    first, second = out["groups"]
    # the first evaluation at or above the rate counts, even if a later one falls below it
    assert first == {
        "value": 0.05,
        "steps_to_solve": [200, 300],
        "solved": "2 of 2",
        "mean_steps_solved": 250.0,
        "median_steps_solved": 250.0,
        "mean_95ci_steps_solved": [-385.31, 885.31],  # t(1) = 12.71, s.e. 50
    }
    assert second["steps_to_solve"] == [None, None] and second["mean_steps_solved"] is None
    assert second["mean_95ci_steps_solved"] is None
    with pytest.raises(ValueError, match="4 runs, not 3 seeds x 2 values"):
        learn_summary(str(path), 3, "learner.tau=0.05,0.1")


def test_reproduce_timing_projects_each_training_from_its_rows(tmp_path):
    import json

    from benchmarks.reproduce_timing import summarise

    run = tmp_path / "fig4.10"
    run.mkdir()
    rows = [
        {"step": 100, "wall_time": 30.0, "chunk_seconds": 25.0},
        {"step": 200, "wall_time": 32.0, "chunk_seconds": 2.0},
        {"step": 300, "wall_time": 34.0, "chunk_seconds": 2.0, "eval_wall_time": 35.0},
        {"step": 300, "wall_time": 50.0, "chunk_seconds": 2.0},  # the resumed sitting's again
        {"step": 400, "wall_time": 60.0, "chunk_seconds": 4.0},  # its first, compiled
        {"step": 500, "wall_time": 62.0, "chunk_seconds": 2.0},
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "config.json").write_text(json.dumps({"train": {"total_steps": 1000, "seeds": 8}}))
    part = tmp_path / "fig6.2" / "parts" / "tank" / "progress" / "tank"
    part.mkdir(parents=True)
    log = [{"step": s, "wall_time": t} for s, t in ((10, 40.0), (20, 60.0), (30, 70.0), (40, 80.0))]
    progress = {"config": {"total_steps": 100, "seeds": 16}, "log": log}
    (part / "progress.json").write_text(json.dumps(progress))

    rec = summarise(str(tmp_path), {})
    r = rec["items"]["fig4.10"]
    # 10 rows of 100 steps: the first at 30 s, 9 more of the median 2 s, and 1 evaluation
    # per 500 steps done, so 2 of 1 s.
    assert r["row_seconds_median"] == 2.0 and r["evaluations_seen"] == 1
    assert r["projected_training_s"] == 30.0 + 9 * 2.0 + 2 * 1.0
    # Fig. 6.2: 10 chunks, the first at 40 s, then the median gap after the first (10 s).
    assert rec["items"]["fig6.2"]["projected_training_s"] == 40.0 + 9 * 10.0
    assert rec["projected_trainings_total_s"] == 50.0 + 130.0
    assert summarise(str(tmp_path), {"fig4.10": 500})["items"]["fig4.10"]["total_steps"] == 500


def test_reproduce_timing_leaves_a_training_without_rows_unprojected(tmp_path):
    from benchmarks.reproduce_timing import summarise

    (tmp_path / "table5.2").mkdir()
    (tmp_path / "table5.2" / "metrics.jsonl").write_text("")
    rec = summarise(str(tmp_path), {"table5.2": 1000})
    assert rec["items"]["table5.2"]["projected_training_s"] is None
    assert rec["projected_trainings_total_s"] is None
