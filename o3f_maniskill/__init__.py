"""O3F for ManiSkill3: importing this package registers every O3F env ID with gymnasium.

    import gymnasium as gym
    import o3f_maniskill  # noqa: F401
    env = gym.make("O3FGrasp-v0", num_envs=1, obs_mode="state")
"""

from o3f_maniskill.config import ENV_IDS, load_env_config
from o3f_maniskill.vulkan import VulkanUnavailableError
from o3f_maniskill import tasks  # noqa: F401  (registers the env IDs)

__all__ = ["ENV_IDS", "load_env_config", "VulkanUnavailableError"]
__version__ = "0.1.0"
