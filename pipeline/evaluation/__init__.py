"""Evaluation of maps against ground truth (paper §3.4, vMAP's and RO-MAP's protocols).

:mod:`~pipeline.evaluation.metrics` (accuracy, completion, completion ratio; crops),
:mod:`~pipeline.evaluation.objects` (object-level protocols over a map's meshes),
:mod:`~pipeline.evaluation.groundtruth` (the ground-truth objects: a Replica scene through the
library's own ingest and clean, a ScanNet scan, or meshes),
:mod:`~pipeline.evaluation.command` (``priorlib evaluate``),
:mod:`~pipeline.evaluation.compare` (``priorlib compare``).
"""
