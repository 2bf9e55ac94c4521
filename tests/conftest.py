import importlib.util
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import o3f_maniskill  # noqa: F401  (registers the env IDs)


SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    """scripts/<name>.py imported as a module (its functions, without running its command line)."""
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def make_grasp_env(**kwargs):
    """A physx_cpu O3FGrasp-v0; physics only unless the test asks for rendering."""
    kwargs.setdefault("obs_mode", "state")
    kwargs.setdefault("render_backend", "none")
    return gym.make("O3FGrasp-v0", num_envs=1, sim_backend="physx_cpu", **kwargs)


@pytest.fixture
def grasp_env():
    env = make_grasp_env()
    yield env
    env.close()


def hold_action(env):
    """A zero action that keeps a pd_ee_delta_pos Panda where it is, gripper open."""
    a = torch.zeros(env.action_space.shape)
    a[..., -1] = 1.0
    return a


def move_tcp(env, goal, gripper, steps, tol=0.004):
    """Drive the TCP toward `goal` (xyz) with pd_ee_delta_pos; stops early once within tol."""
    u = env.unwrapped
    goal = torch.as_tensor(goal, dtype=torch.float32)
    info = None
    for _ in range(steps):
        delta = goal - u.agent.tcp.pose.p[0]
        a = torch.zeros(env.action_space.shape)
        a[..., :3] = (delta / 0.1).clamp(-1, 1) * 1.0
        a[..., 3] = gripper
        _, _, _, _, info = env.step(a)
        if delta.norm() < tol:
            break
    return info


def cube_positions(env):
    p, _ = env.unwrapped.object_poses()
    return p[0].numpy(), env.unwrapped.object_active[0].numpy()


def settle(env, steps=5):
    for _ in range(steps):
        env.step(hold_action(env))


def as_np(x):
    return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x)


class Plan:
    """An option proposer that replays fixed 6-D options in order (a stand-in planner), one env."""

    options_per_episode = 1000  # the plan never ends an episode itself

    def __init__(self, options, space):
        self.options, self.space, self.next = options, space, 0

    def propose(self, scene, mask, new_episode):
        o = torch.tensor([self.options[min(self.next, len(self.options) - 1)]])
        self.next += 1
        return self.space.map(o, scene)


def step_with(venv, proposer, actions):
    """One executor step; the envs whose option ended get `proposer`'s next. As venv.step."""
    from o3f_maniskill.agents.proposers import give_options

    obs, rewards, over, extras = venv.step(actions)
    return give_options(venv, proposer, over, extras["outcome"].episode_over), rewards, over, extras


def tilt_hand(env, angle: float) -> None:
    """Turn a Panda's hand by `angle` rad about the world x axis where it is (the arm re-posed by the arm
    controller's IK, the controller reset): pd_ee_delta_pos then holds that tilt."""
    import math

    from mani_skill.utils.structs.pose import Pose

    u = env.unwrapped
    arm = u.agent.controller.controllers["arm"]
    tcp = u.agent.tcp.pose
    turn = Pose.create_from_pq(q=torch.tensor([[math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0]]))
    turned = u.agent.robot.pose.inv() * Pose.create_from_pq(tcp.p, (turn * Pose.create_from_pq(q=tcp.q)).q)
    qpos = u.agent.robot.get_qpos().clone()
    arm_q = arm.kinematics.compute_ik(turned, qpos)
    qpos[:, :arm_q.shape[1]] = arm_q
    u.agent.robot.set_qpos(qpos)
    u.agent.controller.reset()


def tilt_deg(env) -> float:
    """The tilt (deg) of env 0's Panda hand from level (o3f_maniskill.held_orientation.tilt_deg)."""
    from o3f_maniskill.held_orientation import tilt_deg as tilt

    return float(tilt(env.unwrapped.agent.tcp.pose.q)[0])
