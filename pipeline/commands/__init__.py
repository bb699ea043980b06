"""Commands of ``priorlib`` that are tools around the build (each ``register(subparsers)``,
listed in :data:`pipeline.engine.registry.COMMANDS`): build/stage/status, make-scene /
make-sequence, inspect, mesh, merge, export-clip, import-niceslam. ``evaluate``, ``compare``
and ``report`` register from their own packages."""
