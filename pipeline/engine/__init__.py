"""The engine of the staged, content-keyed DAG: what runs stages, not what they do.

:mod:`~pipeline.engine.build` (one run: lock, ingest, per-object chains, global stages),
:mod:`~pipeline.engine.dag` (content keys, planning, stage records), :mod:`~pipeline.engine.tasks`
(one task in a worker), :mod:`~pipeline.engine.batched` (a stage over a group of objects),
:mod:`~pipeline.engine.executors` / :mod:`~pipeline.engine.workers` (inline, local pool, dask),
:mod:`~pipeline.engine.stage` (the Stage protocol), :mod:`~pipeline.engine.registry` (the stages
and commands by name), :mod:`~pipeline.engine.workflow` (workflow files),
:mod:`~pipeline.engine.workdir` (the work-directory layout), :mod:`~pipeline.engine.lock`,
:mod:`~pipeline.engine.status`.
"""
