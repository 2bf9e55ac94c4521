# agent=auto, the default: train.py picks the recipe for the machine before anything starts.
# Without CUDA (or with train.backend=cpu): the env config's `cpu_agent`, default o3f_cpu, the CPU
# recipe (distill -> planner, 1 h 56 min measured end to end on 2 cores; O3FCollect-v0's is
# o3f_cpu_collect, a planner over the grasping executor; O3FMobileGrasp-v0's o3f_cpu_mobile, the Fetch's). With CUDA: o3f, the paper's recipe (PPO, 30M steps).
# It composes as o3f_cpu (a superset of o3f's keys), so agent.* overrides on the command line work
# before train.py composes again with the agent it picked.
defaults:
  - o3f_cpu
  - _self_

name: auto
