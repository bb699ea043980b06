"""The stages (:class:`pipeline.engine.stage.Stage`), one module each, in run order:
clean, render, frames, synth, fit, embed (per object) and index (over all objects).

Which stages an object runs depends on its source kind
(:data:`pipeline.engine.registry.SOURCE_CHAINS`). A new stage is a module here with a Stage
subclass and one line in :data:`pipeline.engine.registry.PER_OBJECT_STAGES` (or
``GLOBAL_STAGES``).
"""
