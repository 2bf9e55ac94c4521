# agent=auto's CPU recipe for O3FMobileGrasp-v0 (the env config's cpu_agent): the Panda recipe's stages
# (o3f_cpu: distill -> planner) with the Fetch's scripted teacher (agents/scripted_fetch.py), the arm commanded
# by an end-effector twist that the env's IK turns into joint deltas. Ours, not the paper's (its executor learns
# by PPO from its reward alone, on joint angles).
defaults:
  - o3f_cpu
  - _self_

name: o3f_cpu_mobile
recipe: "the CPU recipe for the Fetch, the executor distilled from the Fetch teacher on arm twists, then the planner over it"
task:
  # ours: the arm's twist, turned into joint deltas by the teacher's own IK in the env (o3f_maniskill/arm_twist.py).
  # The Fetch teacher sends the same deltas through this mode as on joint deltas (86.2 % of unblock options, seed
  # 0; with pd_ee_delta_pos ManiSkill's IK turns the gripper from pointing down near the table); a student distilled
  # on the joint deltas themselves (the paper's joint angles, IV-D) reached 1.2 % of held-out options, on this
  # mode (with the teacher's base_blend and the object's fine offset below) 5.0 % (docs/results.md, "O3FMobileGrasp-v0:
  # the arm's twist"), with the goal's fine offset too 56.9 % ("O3FMobileGrasp-v0: the goal's offset at a grasp's resolution")
  control_mode: pd_ee_twist
o3f:
  states:
    # ours: the object's offset from the gripper also at a grasp's resolution (o3f_maniskill/states.py,
    # fine_offset): a student distilled without it stopped 4-7 mm off the object's axis, where the teacher
    # corrects and comes down within 6 mm (docs/results.md, "O3FMobileGrasp-v0: the arm's twist")
    gripper_fine_range: 0.03
    # ours: the goal's offset from the carried object at the same resolution: the student without it carried the
    # object over its goal and held it there, where the teacher lowers it once within 6 mm in xy (its funnel's align)
    goal_fine_range: 0.03
    # ours, off here: the fingers' closing axis in the world (o3f_maniskill/states.py, closing_axis). Traces showed
    # seed 0's student coming down unturned where its teacher asked to turn the fingers 90 degrees to the freer
    # axis; one run with it on lifted the bottle in more of the test scenes where it stands free along x (33 of 40
    # against 26), but no better over all (random 68.0, Table I 90 / 100 / 90, executor 48.8 % against 56.9),
    # within the spread of two training seeds without it (docs/results.md, "O3FMobileGrasp-v0: what limits the
    # random scenes")
    gripper_axis: false
  options:
    # ours (o3f_maniskill/options.py, resting_height): a relocation goal's height is where its object rests at that
    # xy. Without it the planner over the goal-fine executor sent every obstacle to 0.18 m, in the air, where the
    # executor holds it, and the bottle's next lift timed out (docs/results.md, "O3FMobileGrasp-v0: the goal's offset
    # at a grasp's resolution, and goals that rest")
    rest_goals: true
expected_steps_per_s:  # this recipe's own runs on a fast day (2026-12-24, 2 workers): distill 160-185 env steps/s (joint
  # deltas 160-179), planner 150-290 (joint deltas 390-480) (the Collect recipe ran 186 that day against the 84 of train.yaml's day): ~2x longer on a slow one
  # (later that day a slower machine, python3 -c "sum(range(3*10**7))" 0.59 s against 0.36: the whole recipe at 90-106 env steps/s, 40-46 min)
  cpu_per_worker: {distill: 80, planner: 110}
distill:
  # unblock (the planner's kind of option) in half the episodes (ours): on the Panda the turn was learned only
  # after a stage with unblock that frequent (with hard scenes only and the teacher driving 30 % of the options,
  # all changed at once: 0 of 9 turn options reached before, 11 of 14 after; docs/results.md, "More turn data
  # does teach the turn"), and the Fetch teacher turns its fingers on every option
  sampler_modes: [stack, dismantle, random, unblock, unblock, unblock]
