"""The scripted pick-and-place executor on the real simulator: it carries out a planner's two-step
plan on a fixed easy layout (unstack the blocker, then grasp and lift the target: task success)."""

from o3f_maniskill.agents.scripted import ScriptedExecutor
from o3f_maniskill.config import load_agent_config, load_o3f_config
from o3f_maniskill.batched_env import make_vec_env
from o3f_maniskill.executor_env import ExecutorVecEnv
from o3f_maniskill.agents.proposers import start_options
from conftest import Plan, step_with


def test_scripted_executor_unstacks_then_lifts_the_target():
    # layout 1 (easy): target at (-0.10, -0.12) on the table, one cube on top of it, a tower elsewhere
    env = make_vec_env("O3FGrasp-v0", 1, backend="cpu", layout=1)
    try:
        plan = [[-0.10, -0.12, 0.075, 0.02, -0.25, 0.025],   # the blocker -> a free table spot
                [-0.10, -0.12, 0.025, 0.0, 0.0, 0.0]]        # the target -> the task's lift goal
        venv = ExecutorVecEnv(env, load_o3f_config("cpu"), seed=0)
        plan = Plan(plan, venv.option_space)
        obs = start_options(venv, plan)
        executor = ScriptedExecutor(load_agent_config("o3f")["scripted_executor"])
        first = venv.current_options()
        assert int(first.object_index) == 1 and not bool(first.is_task)  # the blocker first
        reached, success = [], False
        for _ in range(250):
            obs, _, over, extras = step_with(venv, plan, executor(obs))
            o = extras["outcome"]
            if over.any():
                reached.append(bool(o.option_reached[0]))
            if bool(o.success[0]):
                success = True
                break
        assert reached[0], "the blocker was not moved to its spot"
        assert success and reached[:2] == [True, True], f"options ended {reached}; the target was never lifted"
    finally:
        env.close()
