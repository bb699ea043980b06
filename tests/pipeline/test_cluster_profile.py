"""The SLURM profile builds a real dask-jobqueue SLURMCluster job script (nothing is submitted)."""

from pathlib import Path

from pipeline.engine.executors import make_jobqueue_cluster
from pipeline.engine.workflow import load_workflow

ROOT = Path(__file__).resolve().parents[2]


def test_slurm_profile_makes_a_job_script():
    wf = load_workflow(ROOT / "workflows" / "slurm.yaml")
    assert wf.execution.executor == "dask" and wf.execution.cluster == "slurm"
    opts = dict(wf.execution.cluster_options, local_directory="/tmp", log_directory=None)
    cluster = make_jobqueue_cluster("slurm", opts, jobs=0)  # jobs=0: submit nothing
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH -p gpu" in script and "#SBATCH --gres=gpu:1" in script
    assert "#SBATCH -t 04:00:00" in script and "--nworkers 2" in script
