# agent=auto's CPU recipe for O3FMobileGrasp-v0 (the env config's cpu_agent): the Panda recipe's stages
# (o3f_cpu: distill -> planner) with the Fetch's scripted teacher (agents/scripted_fetch.py) on joint deltas.
# Ours, not the paper's (its executor learns by PPO from its reward alone).
defaults:
  - o3f_cpu
  - _self_

name: o3f_cpu_mobile
recipe: "the CPU recipe for the Fetch, the executor distilled from the Fetch teacher on joint deltas, then the planner over it"
task:
  # paper IV-D: the executor commands the joints' angles; the Fetch teacher reaches 82.5-83.8 % of unblock
  # options on joint deltas (docs/results.md, "Goals out of the basket's walls"), where with pd_ee_delta_pos
  # the arm's IK turns the gripper from pointing down near the table
  control_mode: pd_joint_delta_pos
expected_steps_per_s:
  cpu_per_worker: {distill: 8.5}  # the first Fetch distillation: 17 env steps/s on 2 workers, with other runs beside it
distill:
  # unblock (the planner's kind of option) in half the episodes (ours): on the Panda the turn was learned only
  # once unblock options were that frequent (0 of 9 turn options reached before, 11 of 14 after: docs/results.md,
  # "More turn data does teach the turn"), and the Fetch teacher turns its fingers on every option
  sampler_modes: [stack, dismantle, random, unblock, unblock, unblock]
