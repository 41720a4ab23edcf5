"""The same trained policies scored by the reacher's success rule and by the earlier, lenient one.

``python -m benchmarks.rule_change RUN_DIR --out FILE.json`` loads the run's latest
checkpoint (every seed) and evaluates it twice on the same episodes:

- ``rule``: the task's rule (:class:`envs.rules.ReachAndHold`: the tank never empties, the
  first touch comes by mid-episode, then within 0.1 m on average);
- ``lenient``: the evaluation nebjax used before the task owned its rule: a first touch at
  any step (the last one included) within 0.05 m, then within 0.1 m on average, whatever
  happened to the tank.

So the file shows how much of a success figure measured the old way the rule takes away.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import device_info, write_json
from envs.rules import ReachAndHold
from train import checkpoint
from train.loop import Trainer


@dataclasses.dataclass(frozen=True)
class Lenient:
    """Reach at any step within 0.05 m, then hold under 0.1 m; the tank is not looked at."""

    steps: int
    metrics: tuple[str, ...] = ("distance",)

    def __call__(self, trace):
        rule = ReachAndHold(reach_distance=0.05, reach_by=self.steps, hold_distance=0.1)
        return rule({**trace, "tank/depleted": jnp.zeros_like(trace["tank/depleted"])})


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--out", required=True)
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--seed", type=int, default=123)
    args = p.parse_args(argv)
    trainer = Trainer.from_run(args.run_dir, eval_envs=args.episodes)
    tc = trainer.config
    step, params = checkpoint.restore_params(args.run_dir, trainer.params_like())
    key = jax.random.PRNGKey(args.seed)
    keys = trainer.eval_keys(key)
    sweep = trainer.sweep_argument()
    out = {
        "device": device_info(),
        "run_dir": args.run_dir,
        "step": step,
        "episodes_per_seed": args.episodes,
        "seeds": tc.runs,
    }
    rules = {"rule": trainer.success_rule, "lenient": Lenient(trainer.episode_length)}
    for name, rule in rules.items():
        trainer.success_rule = rule
        ev = jax.device_get(trainer.evaluate_fn()(params["actor"], keys, sweep))
        out[name] = {k: np.atleast_1d(v).astype(float).tolist() for k, v in ev.items()}
    write_json(args.out, out)
    print(json.dumps({k: out[k]["eval/success_rate"] for k in rules}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
