"""priorlib's online side: camera conventions, the object library, retrieval, the object model.

``online.Library`` is :class:`online.library.Library` (imported on first use, so ``import online``
stays light).
"""


def __getattr__(name: str):
    if name == "Library":
        from online.library import Library

        return Library
    raise AttributeError(f"module 'online' has no attribute {name!r}")
