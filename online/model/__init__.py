"""The neural object model (hash grids + MLP heads), its rendering, fitting, storage, meshing.

Heavy pieces are imported lazily by the submodules; importing this package is cheap.
"""

from online.model.config import FitConfig, ModelConfig

__all__ = ["ModelConfig", "FitConfig"]
