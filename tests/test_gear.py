"""The tank is charged in joint units: torque = gear * actuator force, whatever the gear."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.base import State

from envs.base import MjxEnv
from nebjax import TankConfig
from nebjax.wrapper import NEBWrapper, actuated_qpos_addresses

XML = """
<mujoco>
  <option timestep="0.01" integrator="RK4"/>
  <worldbody>
    <body name="link">
      <joint name="hinge" type="hinge" axis="0 0 1" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.05" density="10"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hinge" gear="{gear}" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
"""


class Hinge(MjxEnv):
    def __init__(self, gear: float):
        super().__init__(XML.format(gear=gear), n_substeps=2)

    def reset(self, rng):
        data = self.pipeline_init(jnp.zeros(1), jnp.zeros(1))
        return State(data, data.qvel, jnp.zeros(()), jnp.zeros(()), {}, {})

    def step(self, state, action):
        data = self.pipeline_step(state.pipeline_state, action)
        return state.replace(pipeline_state=data, obs=data.qvel)


@pytest.mark.parametrize("gear", [1.0, 3.0])
def test_energy_out_uses_the_joint_torque(gear):
    env = NEBWrapper(Hinge(gear), TankConfig(e0=50.0, e_max=100.0), potential=lambda s: 0.0)

    @jax.jit
    def rollout(actions):
        def body(state, a):
            nstate = env.step(state, a)
            dq = nstate.pipeline_state.qpos - state.pipeline_state.qpos
            return nstate, (nstate.info["tank"].energy_out, dq, nstate.pipeline_state.qfrc_actuator)

        return jax.lax.scan(body, env.reset(jnp.zeros(2, jnp.uint32)), actions)[1]

    actions = jnp.array([[0.8], [0.8], [-0.5], [-0.5], [0.0], [0.3]])
    e_out, dq, qfrc = jax.device_get(rollout(actions))
    tau = gear * np.asarray(actions)
    np.testing.assert_allclose(qfrc, tau, rtol=1e-6)  # MuJoCo's joint force: gear * ctrl
    expected = np.where(tau * dq > 0, tau * dq, 1.0 * tau**2)
    np.testing.assert_allclose(e_out, expected, rtol=1e-5, atol=1e-9)
    assert (tau * dq > 0).any() and (tau * dq <= 0).any()  # both branches


def test_actuated_qpos_addresses_follow_each_joints_qpos_address():
    """A free joint (7 qpos) and a ball (4) ahead of the actuated joints, and actuators listed
    in another order than their joints: joint ids and qpos addresses differ."""
    model = mujoco.MjModel.from_xml_string("""
<mujoco>
  <worldbody>
    <body name="base"><freejoint/><geom size="0.1"/>
      <body name="b1"><joint name="ball" type="ball"/><geom size="0.1"/>
        <body name="b2"><joint name="hinge" type="hinge"/><geom size="0.1"/>
          <body name="b3"><joint name="slide" type="slide"/><geom size="0.1"/></body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="slide"/><motor joint="hinge"/></actuator>
</mujoco>
""")
    want = [model.joint("slide").qposadr[0], model.joint("hinge").qposadr[0]]
    assert want == [12, 11]  # 7 (free) + 4 (ball), then the hinge's one
    np.testing.assert_array_equal(actuated_qpos_addresses(model), want)
