# @package _global_
# A SLURM sweep: one SLURM job (array task) per run of the multirun, submitted and waited for by
# hydra-submitit-launcher (`pip install hydra-submitit-launcher`).  Fill in the fields marked FILL IN
# (here, or on the command line as below) for your cluster; a field left null is sbatch's default.
#
#   python -m experiments.run -m experiment=fairing_sweep sweep=slurm hydra.launcher.partition=cpu \
#       [hydra.launcher.account=myproject] [hydra.launcher.timeout_min=30]
#
# The command stays in the foreground until every job has finished (run it in tmux/screen or with nohup),
# then the experiment's GatherCallback writes the gathered results into the sweep directory, which must be
# on a file system that the compute nodes share with the submitting node (the default multirun/... under
# the working directory usually is).  submitit's logs and pickles go to <sweep dir>/.submitit/<job id>/.
# The nodes need the same environment: activate it in `setup`, e.g.
#   hydra.launcher.setup='["source /path/to/venv/bin/activate"]'
defaults:
  - override /hydra/launcher: submitit_slurm

# torch threads per job: the CPUs SLURM gave the task (SLURM_CPUS_PER_TASK, set from cpus_per_task)
threads: ${oc.decode:${oc.env:SLURM_CPUS_PER_TASK,1}}
progress: false

hydra:
  launcher:
    partition: null         # FILL IN: the SLURM partition (`sinfo -s` lists them; null: the cluster's default)
    account: null           # FILL IN if your cluster bills an account (sbatch --account)
    qos: null               # optional quality of service (sbatch --qos)
    timeout_min: 60         # wall-clock limit per job, minutes (rotation3 at the default size: a few minutes)
    cpus_per_task: 2        # CPUs per job; also the job's torch thread count (see `threads`)
    mem_gb: 4               # memory per job, GB
    gpus_per_node: null     # e.g. 1 with device=cuda
    nodes: 1
    tasks_per_node: 1
    array_parallelism: 64   # at most this many jobs of the sweep run at once
    setup: null             # shell lines run before each job, e.g. ["source /path/to/venv/bin/activate"]
    additional_parameters: {}  # any other sbatch option, e.g. {mail-user: me@example.org, mail-type: END}
