# Slurm through submitit: one array task per sweep job.
#   rldc-train -m experiment=fig2 hydra/launcher=slurm \
#     hydra.launcher.partition=<partition> hydra.launcher.account=<account>
# Every value below is a placeholder to check against your cluster; the partition and account
# may also come from the environment (RLDC_SLURM_PARTITION, RLDC_SLURM_ACCOUNT).
# Jobs write into ${hydra.sweep.dir} (a shared filesystem path), and submitit's logs into
# ${hydra.sweep.dir}/.submitit/<job id>/. Run the command from the repository root on a node
# where the venv is reachable (or list its activation in `setup`).
defaults:
  - submitit_slurm

partition: ${oc.env:RLDC_SLURM_PARTITION,null}  # e.g. cpu, short
account: ${oc.env:RLDC_SLURM_ACCOUNT,null}
qos: null
timeout_min: 60  # per job; a paper-scale tabular run of the full presets takes ~1-3 minutes
cpus_per_task: 1  # tabular RLDC is single-threaded (threads=1); raise with learner=dqn
mem_gb: 4
gpus_per_node: null  # learner=dqn device=cuda: set 1 (and a GPU partition)
tasks_per_node: 1
nodes: 1
array_parallelism: 64  # most array tasks running at once
max_num_timeout: 0  # resubmissions on timeout; runs can resume via train.resume=<run dir>
setup: []  # shell lines run before each job, e.g. ["source /path/to/venv/bin/activate"]
additional_parameters: {}  # any other sbatch option, e.g. {mail-type: END}
