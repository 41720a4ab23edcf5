"""benchmarks.power_budget: what sets the reacher's average power (Fig. 4.10)."""

from __future__ import annotations

import json

import pytest

from benchmarks import power_budget


@pytest.mark.integration  # one MJX rollout program: half a minute on the 2-core CPU
def test_power_grows_with_the_actions_size_in_one_program():
    settings = [("small", "gauss", 0.2), ("uniform", "uniform", 1.0), ("full", "sign", 1.0)]
    out = power_budget.rollouts(settings, episodes=8, steps=40)
    assert out["small"]["power_w"] < out["uniform"]["power_w"] < out["full"]["power_w"]
    assert out["small"]["power_w"] > 0
    assert all(0.0 <= v["emptied_share"] <= 1.0 for v in out.values())
    lines = power_budget.summary_lines({"settings": out})
    assert lines[0].startswith("Actions no policy chose, K = 1000: small ")


def test_item_power_reads_each_k_first_chunk_and_last_half(tmp_path):
    # One seed per K (8, 1000); episodes of 100 steps at 0.1 s: energy / 10 s is the power.
    rows = [
        {"step": 100 * (i + 1), "episode_energy_out": [e8, e1000], "episode_length": [100, 100]}
        for i, (e8, e1000) in enumerate([(8.0, 40.0), (6.0, 30.0), (4.0, 20.0), (2.0, 10.0)])
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (tmp_path / "config.json").write_text(
        json.dumps(
            {
                "train": {"env": "reacher2d", "seeds": 1, "sweep": "k=8,1000"},
                "learner": {},
                "tank": {},
                "env": {"omega_max": 0.0},
            }
        )
    )
    out = power_budget.item_power(str(tmp_path))
    assert out["8"]["first_chunk_w"] == pytest.approx([0.8])
    assert out["1000"]["first_chunk_w"] == pytest.approx([4.0])
    assert out["1000"]["last_half_w"] == pytest.approx([1.5])  # (2.0 + 1.0) / 2
    assert out["1000"]["highest_chunk_w"] == pytest.approx(4.0)
