"""The iteration profile attributes traced op time to the loop's named scopes."""

import jax
import jax.numpy as jnp

from benchmarks import iteration_profile as ip


def test_phase_of_reads_the_innermost_known_scope():
    assert ip.phase_of("jit(chunk)/while/body/env_step/sin") == "env_step"
    assert ip.phase_of("jit(chunk)/while/body/while/body/critic_update/dot_general") == (
        "critic_update"
    )
    assert ip.phase_of("jit(chunk)/while/body/add") == "other"
    # A phase's name must be a whole path part, not a substring of another name.
    assert ip.phase_of("jit(chunk)/my_env_step_helper/add") == "other"


def _scoped(x):
    def body(c, _):
        with jax.named_scope("env_step"):
            c = jnp.sin(c) @ c
        with jax.named_scope("critic_update"):
            c = jnp.tanh(c @ c.T)
        return c, None

    return jax.lax.scan(body, x, None, length=3)[0]


def test_trace_of_a_scoped_program_is_attributed_to_its_phases(tmp_path):
    x = jnp.ones((128, 128))
    compiled = jax.jit(_scoped).lower(x).compile()
    phases = ip.op_phases(compiled.as_text())
    assert {"env_step", "critic_update"} <= set(phases.values())
    jax.block_until_ready(compiled(x))
    with jax.profiler.trace(str(tmp_path), create_perfetto_trace=True):
        jax.block_until_ready(compiled(x))
    found = ip.phase_times(ip.load_trace(str(tmp_path)), phases)
    assert found["ops_counted"] > 0
    assert found["seconds"].get("env_step", 0) > 0
    assert found["seconds"].get("critic_update", 0) > 0


def test_phase_times_skips_control_flow_and_other_processes():
    phases = {"while.1": "other", "fusion.2": "env_step", "dot.3": "actor_update"}
    events = [
        {"ph": "M", "name": "process_name", "pid": 7, "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
        {"ph": "X", "pid": 7, "name": "while.1", "dur": 1000.0, "args": {"hlo_op": "while.1"}},
        {"ph": "X", "pid": 7, "name": "k", "ts": 5.0, "dur": 10.0, "args": {"hlo_op": "fusion.2"}},
        {"ph": "X", "pid": 7, "name": "dot.3", "ts": 40.0, "dur": 30.0},
        {"ph": "X", "pid": 1, "name": "host", "dur": 500.0, "args": {"hlo_op": "fusion.2"}},
    ]
    found = ip.phase_times(events, phases)
    assert found["ops_counted"] == 2
    assert abs(found["seconds"]["env_step"] - 10e-6) < 1e-12
    assert abs(found["seconds"]["actor_update"] - 30e-6) < 1e-12
    assert "other" not in found["seconds"]
    # From the first counted op's start (5 us) to the last one's end (70 us).
    assert abs(found["span_seconds"] - 65e-6) < 1e-12


def test_instructions_without_metadata_are_other():
    hlo = """
  %fusion.2 = f32[4]{0} fusion(f32[4]{0} %p), metadata={op_name="jit(chunk)/env_step/sin"}
  %copy.7 = f32[4]{0} copy(f32[4]{0} %fusion.2)
  ROOT %dot.3 = f32[] dot(%copy.7, %copy.7), metadata={op_name="jit(f)/actor_update/dot"}
"""
    assert ip.op_phases(hlo) == {
        "fusion.2": "env_step",
        "copy.7": "other",
        "dot.3": "actor_update",
    }
