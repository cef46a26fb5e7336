"""The machinery of ``python -m protocols.study`` (campaigns of runs on Dask): the task
files and their locks (:mod:`~protocols.studies.files`), the tasks themselves
(:mod:`~protocols.studies.tasks`), the tables and figures of a study
(:mod:`~protocols.studies.report`) and the strain-probe study of [LaRagione2024]
(:mod:`~protocols.studies.laragione`, :mod:`~protocols.studies.laragione_figures`)."""

from __future__ import annotations
