# python eval.py env=<ID> [checkpoint=PATH] [key=value ...]: a trained policy on a seeded test set.
# checkpoint: newest, a model_<i>.pt, a run folder (its newest checkpoint), `scripted` (with eval.options), or a list [a,b,c,d,e], one per
# training seed: the tables then give mean +- std over them, one row per method (the agent's `method`).
# The test suites and the table's columns come from env/<ID>.yaml (test_suites, table_columns); the
# O3F state layer each policy needs comes from its run folder's config.yaml.
defaults:
  - env: O3FGrasp-v0
  - override hydra/job_logging: disabled
  - override hydra/hydra_logging: disabled
  - _self_

checkpoint: newest          # newest: the most recent checkpoint of any run under runs/<env>/ (make eval with no ARGS)
seed: 0                     # the test-set seed: episode seeds 2**31 + seed * 100000 + ..., never a training seed

eval:
  episodes: 100             # per random suite (level); paper: 100-episode success rates (authors' code: the mean of the last 100 episodes, docs/sources.md "Evaluation")
  fixed_episodes: 10        # per fixed layout (ours: only the robot's start noise varies between them)
  suites: null              # null: all of env.test_suites; or a list, e.g. [easy,hard]
  num_envs: null            # null: 2048 on physx_cuda (capped at the test set's size), one per CPU core on CPU workers
  backend: auto             # auto (physx_cuda when torch sees CUDA) | gpu | cpu
  device: null              # policy device; null: the backend's
  executor: auto            # auto: as the run was trained (train.executor) | learned | scripted
  stochastic: false         # sample the executor's actions instead of its mean, on the test set or eval.options (seeded by `seed`,
                            # not reproducible across env counts); refused for VPG (greedy) and a scripted executor
  planner_no_repeat: null   # ours, a scripted rule: after an option that missed its goal the planner cannot pick that object again at once (agents/proposers.py, PlannerOptions); null: as the run trained (agent.planner.no_repeat), true / false: on / off; rows with it say "(no-repeat rule, scripted)" unless eval.method names them
  planner_skip_reached: null # ours, a scripted rule: an option whose object already lies at its goal (it would end at once) is not given; the planner's choice goes to the next nearest object (agents/proposers.py, skip_reached); null: as the run trained (agent.planner.skip_reached), true / false: on / off; rows with it say "(skip-reached rule, scripted)" ("(no-repeat and skip-reached rules, scripted)" with both) unless eval.method names them
  planner_stochastic: false # sample the planner's options (as training does) instead of its most likely one (seeded the same way;
                            # the rows say "(sampled options)" unless eval.method names them). The authors' figures are training
                            # success (the last 100 training episodes, options sampled; docs/sources.md "Evaluation");
                            # the default, deterministic, is the stricter test.
  free_goals: null          # null: the option space the run trained in; true / false: free goals (ours, scripted geometry:
                            # o3f_maniskill/free_goals.py) on / off for this evaluation; rows with them on say "(free goals)"
                            # unless eval.method names them (results.json records it per checkpoint); not with eval.options
  method: null              # row label for all checkpoints; null: each agent config's `method` (O3F)
  out_dir: null             # null: <run>/eval/<checkpoint>-seed<seed>[-sampled][-stochastic][-no_repeat|-repeats][-skip_reached|-no_skip_reached][-free_goals|-no_free_goals][-held|-not_held][-gripper_floor<F>]/ for one checkpoint, runs/<env>/eval/<time>/ for several
  paper_rows: true          # print the paper's own figures (env.paper_results) under ours
  oet_pictures: true        # oet_<suite>.png: the planner's OET of each suite's first test scene
  progress: true
  video: false              # record mp4s with ManiSkill's RecordEpisode (GPU or lavapipe), options drawn in
  video_episodes: 2         # per video suite: its first test episodes (the same scenes as the table's)
  video_suites: null        # null: the table's columns (the levels)
  video_size: [512, 512]    # human render camera, pixels (width, height)
  video_fps: 30
  # The executor alone on N sampled options (o3f_maniskill/option_eval.py), instead of the test set;
  # checkpoint=scripted evaluates the scripted teacher.
  options: null             # N options, or null: the test set above
  option_modes: null        # sampler modes (sampling.py), e.g. [stack,dismantle,random,unblock]; null: the run's
  option_tolerance: train   # train (0.02 m, the executor's training success) | deploy (0.05 m)

hydra:
  run:
    dir: .
  output_subdir: null
