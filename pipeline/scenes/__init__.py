"""Scenes and sequences made for tests, demos and benchmarks: small Replica-format scenes with
the traps the clean stage must handle (:mod:`~pipeline.scenes.synthetic`) and RGB-D sequences
rendered from a Replica-format scene (:mod:`~pipeline.scenes.make_sequence`)."""
