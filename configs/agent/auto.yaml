# agent=auto, the default: train.py picks the recipe for the machine before anything starts.
# Without CUDA (or with train.backend=cpu): o3f_cpu, the CPU recipe (distill -> PPO fine-tuning ->
# planner, within ~2.5 hours on 2 cores). With CUDA: o3f, the paper's recipe (PPO, 30M steps).
name: auto
