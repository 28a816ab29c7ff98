"""Rendering on a Dask distributed cluster: ``render_cluster`` splits a render's passes into tasks of whole
pass blocks, workers keep the stage prepared between tasks, and the merged image is the local one bit for bit.
See docs/cluster.md."""

from .client import ClusterError, cluster_frames, connect, plan_tasks, render_cluster, stage_job, tls_security
from .worker import StageJob, StageOpenError

__all__ = [
    "ClusterError", "StageJob", "StageOpenError", "cluster_frames", "connect", "plan_tasks", "render_cluster",
    "stage_job", "tls_security",
]  # fmt: skip
