# The page of `rldc-train --help`. rldc.cli.train renders this template itself, without composing
# a config (Hydra's own rendering composes every group first and takes seconds), and fills
# $APP_CONFIG_GROUPS from the group folders beside this one; `rldc-train --hydra-help` is Hydra's
# page of its own flags.
app_name: rldc-train
header: |-
  rldc-train: train a policy of the UAV-swarm MEC system (RLDC) on its simulator and evaluate it.
  Every option is key=value (Hydra's override grammar); the defaults train tabular RLDC on the
  paper's scenario. Terms: docs/glossary.md.

  usage: rldc-train [-m] [group=choice ...] [key=value ...]
    -m, --multirun   a sweep: comma-separated values (seed=0,1,2) give one job each; it ends with
                     a table of the jobs' evaluations (runs/sweeps/<name>/sweep_table.md)
footer: |-
  Outputs: a run writes runs/<name>/<overrides>/ (a sweep job runs/sweeps/<name>/<n>_<overrides>/):
  summary.json (evaluation, budget, resolved config, git revision), metrics.csv,
  config.json, checkpoint.pt and TensorBoard events (tensorboard --logdir runs).

  More: rldc-train --cfg job [overrides] prints every key of the composed config with its value;
  rldc-eval --help evaluates a saved run; docs/experiments.md (presets, sweeps, launchers).
template: |-
  ${hydra.help.header}

  == Config groups (group=choice) ==
    env             the scenario (M leaders, N followers, K devices, ...; SI units)
    algo            which of the six decisions are learned and which follow a fixed rule
    learner         how a learned decision is represented (Q-tables, DQN heads, ...)
    rewards         the six per-decision rewards (paper: as printed)
    experiment      a preset holding its own sweep (the paper's figures, ablation, ...)
    hydra/launcher  where sweep jobs run: local (joblib, one job per core), slurm (submitit)
   choices (* marks the default):
  $APP_CONFIG_GROUPS

  == Common keys (key=value) ==
    seed=0                    training seed (evaluation episodes are the same for every run)
    train.episodes=300        training episodes
    train.slots=100           slots per episode (T; one slot is env.tau = 30 s)
    train.batch_envs=1        environments stepped together
    train.checkpoint_every=50 episodes between checkpoints (0: at the end only)
    train.resume=DIR          continue the run in DIR with its saved config (or extend its budget)
    train.overwrite=false     true: remove a run already in the output directory first
    eval.episodes=5           evaluation episodes (greedy acting, no learning, no exploration)
    eval.every=50             training episodes between evaluations (and always at the end)
    env.<key>=V               a scenario parameter, named as in the paper (env.K=1000, env.v=30)
    algo.<d>=learn|RULE       learn decision d (er ap lt dc ft td) or follow a rule (greedy, ...)
    rewards.<d>=MODE          one decision's reward mode
    learner.explore.<key>=V   exploration, one group for every learner:
      .epsilon=E              exploration rate (epsilon-greedy), reached after the decay
      .epsilon_start=E        ... falling linearly from this one
      .decay=F                fraction of the training slots over which epsilon and the guide decay
      .guide=P                exploration takes the greedy heuristic's action with probability P
      .anchor=M               act as greedy unless a learned Q beats it by more than M (0: off)
    device=auto               auto, cpu or cuda
    threads=1                 torch threads of a run (a sweep job keeps 1 per core)
    name=default              the runs/<name>/ folder
    progress=auto             progress bar: auto, on or off
    tensorboard=true          write TensorBoard events

  ${hydra.help.footer}
