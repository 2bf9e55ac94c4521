"""Every agent config builds both policies' rsl-rl PPO (synthetic observations, no simulator)."""

import pytest
import torch
from tensordict import TensorDict

from o3f_maniskill.agents.ppo_runner import build_ppo
from o3f_maniskill.config import load_agent_config

GRID = (25, 35, 17)


def executor_obs(b):
    return TensorDict(oet=torch.zeros((b, 1, *GRID), dtype=torch.uint8), joints=torch.zeros(b, 9),
                      option=torch.zeros(b, 7), gripper=torch.zeros(b, 6), batch_size=[b])


def planner_obs(b):
    return TensorDict(oet=torch.zeros((b, 1, *GRID), dtype=torch.uint8), joints=torch.zeros(b, 9),
                      task=torch.zeros(b, 7), batch_size=[b])


@pytest.mark.parametrize("name", ["o3f", "o3f_cpu", "o3f_authors"])
def test_agent_config_builds_both_levels(name):
    cfg = load_agent_config(name)
    ex = build_ppo(executor_obs(2), 2, 4, cfg["executor"], cfg["num_steps_per_env"], "cpu")
    k = cfg["planner"]["decisions_per_update"]
    pl = build_ppo(planner_obs(k), k, 6, cfg["planner"], 1, "cpu")
    assert ex.learning_rate == pytest.approx(3e-4) and pl.learning_rate == pytest.approx(3e-4)  # paper V
    assert ex.actor(executor_obs(2)).shape == (2, 4) and pl.actor(planner_obs(3)).shape == (3, 6)
    assert type(pl.actor.distribution).__name__ == "BetaDistribution"
    if name == "o3f_authors":  # mini-batch sizes 128 / 16 become rsl-rl's mini-batch counts
        assert ex.num_mini_batches == 2 * 2048 // 128 and pl.num_mini_batches == 64 // 16
        assert ex.num_learning_epochs == 10 and ex.entropy_coef == 0.0 and ex.normalize_advantage_per_mini_batch
    if name == "o3f_cpu":
        assert pl.actor.encoders["oet"].conv[0].stride == (2, 2, 2)


def test_the_local_window_agent_reads_the_window_and_says_when_the_env_lacks_it():
    cfg = load_agent_config("o3f_cpu_local")
    obs = executor_obs(2)
    with pytest.raises(ValueError, match=r"obs_groups name \['oet_local'\].*\+\+o3f.oet.local_crop=\[7,7,7\]"):
        build_ppo(obs, 2, 7, cfg["executor"], cfg["num_steps_per_env"], "cpu")
    obs["oet_local"] = torch.zeros((2, 1, 7, 7, 7), dtype=torch.uint8)
    ex = build_ppo(obs, 2, 7, cfg["executor"], cfg["num_steps_per_env"], "cpu")
    for model in (ex.actor, ex.critic):
        assert model.encoders["oet"].conv[0].stride == (2, 2, 2)  # o3f_cpu's strided encoder for the whole OET
        assert model.encoders["oet_local"].encoding == "onehot" and model.encoders["oet_local"].conv[0].stride == (1, 1, 1)
    assert ex.actor(obs).shape == (2, 7)


def test_model_signatures_name_the_select_head_only_where_it_is_set():
    from o3f_maniskill.agents.ppo_runner import model_signature

    cfg = load_agent_config("o3f_cpu")["planner"]
    plain = model_signature(cfg)
    assert "select_head" not in plain["actor"] and "select_head" not in plain["critic"]
    cfg["actor"]["select_head"] = {"group": "oet"}
    head = model_signature(cfg)
    assert head["actor"]["select_head"] == {"group": "oet"} and head != plain
    cfg["actor"]["select_head"] = {"group": "oet", "channels": [8, 8]}
    assert model_signature(cfg) != head


def test_model_signatures_name_the_window_encoder_only_where_it_is_set():
    from o3f_maniskill.agents.checkpoint import load_checkpoint
    from o3f_maniskill.agents.ppo_runner import model_signature

    plain, local = (model_signature(load_agent_config(n)["executor"]) for n in ("o3f_cpu", "o3f_cpu_local"))
    assert "group_encoder_cfg" not in plain["actor"] and "group_encoder_cfg" not in plain["critic"]
    assert local["actor"]["group_encoder_cfg"]["oet_local"]["encoding"] == "onehot" and local != plain
    shipped = load_checkpoint("pretrained/O3FGrasp-v0/model_979.pt")  # trained before the window existed
    assert model_signature(shipped["cfg"]["executor"]) == shipped["signature"]["executor_model"]
