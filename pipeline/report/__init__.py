"""``priorlib report``: one self-contained HTML page (:mod:`~pipeline.report.page`) with inline
SVG plots and embedded images (:mod:`~pipeline.report.plots`), template in ``templates/``."""
