"""O3F ManiSkill tasks (installed as o3f_maniskill.tasks); importing registers their env IDs."""

from o3f_maniskill.tasks.collect import O3FCollectEnv
from o3f_maniskill.tasks.grasp import O3FGraspEnv
from o3f_maniskill.tasks.mobile_grasp import O3FMobileGraspEnv
from o3f_maniskill.tasks.table import ClutterTableEnv

__all__ = ["ClutterTableEnv", "O3FCollectEnv", "O3FGraspEnv", "O3FMobileGraspEnv"]
