# Cluster profile: the paper's settings, per-object tasks on a SLURM cluster through dask-jobqueue.
#   priorlib build /data/replica/room_0 -o /scratch/room_0.h5 --workflow workflows/slurm.yaml
# Needs `pip install 'priorlib[cluster]'` and a shared filesystem for the work directory.
# Alternatively start a scheduler yourself and pass `--executor dask --scheduler tcp://HOST:8786`.
name: slurm
description: paper settings on SLURM (dask-jobqueue), one object per task
execution:
  executor: dask
  cluster: slurm
  jobs: 8                     # batch jobs to ask for
  cluster_options:            # keyword arguments of dask_jobqueue.SLURMCluster
    queue: gpu
    cores: 8
    processes: 2              # dask workers per job
    memory: 32GB
    walltime: "04:00:00"
    job_extra_directives: ["--gres=gpu:1"]
    local_directory: $TMPDIR
    log_directory: slurm-logs
