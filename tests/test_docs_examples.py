"""Every Python example in README.md and docs/ runs as written.

Examples that stand for code of the reader's own (``my_env``, a ``Pusher`` task) get the test
suite's point-mass task (tests/toy_env.py) under those names. README's training example is run,
with checks on what it wrote, by tests/test_api.py.
"""

from __future__ import annotations

import glob
import os
import re

import jax
import pytest
from toy_env import PointConfig, PointMass

import envs
from envs import registry
from nebjax import TankConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAGES = ["README.md", *sorted(os.path.relpath(p, ROOT) for p in glob.glob(f"{ROOT}/docs/*.md"))]


def _blocks() -> list[tuple[str, str]]:
    """(``page:line``, code) of every ```python block."""
    out = []
    for page in PAGES:
        text = open(os.path.join(ROOT, page)).read()
        for m in re.finditer(r"```python\n(.*?)```", text, re.S):
            out.append((f"{page}:{text[: m.start()].count(chr(10)) + 1}", m.group(1)))
    return out


def _trains(code: str) -> bool:
    return "train.run(" in code


BLOCKS = _blocks()


def test_every_page_with_examples_is_found_and_the_training_example_is_tested_elsewhere():
    from test_api import _readme_example

    assert len(BLOCKS) >= 5, BLOCKS
    training = [code for _, code in BLOCKS if _trains(code)]
    assert training == [_readme_example()]  # the one left out here is test_api's


RUN_HERE = [b for b in BLOCKS if not _trains(b[1])]


@pytest.mark.parametrize("where, code", RUN_HERE, ids=[b[0] for b in RUN_HERE])
def test_example_runs(where, code):
    namespace = {
        "jax": jax,
        "envs": envs,
        "TankConfig": TankConfig,
        "my_env": PointMass(PointConfig()),  # "your own brax-API MJX env"
        "Pusher": PointMass,
        "PusherConfig": PointConfig,
    }
    before = set(registry._REGISTRY)
    try:
        exec(compile(code, where, "exec"), namespace)
        added = set(registry._REGISTRY) - before
        assert added == ({"pusher"} if "envs.register(" in code else set()), added
    finally:  # an example that registers a task leaves the registry as it was
        for name in set(registry._REGISTRY) - before:
            del registry._REGISTRY[name]
