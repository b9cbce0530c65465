"""Validation campaigns: many simulated run-sets, each analysed, summarised as detection statistics.

``./rattle campaign SPEC.yaml --out DIR`` (:mod:`.command`): the SPEC (:mod:`.spec`) expands into
one task per run-set; each task (:mod:`.tasks`) simulates its run-set from its seed and analyses
it on a Dask cluster (:mod:`.engine`); the summary (:mod:`.summary`) gives the confusion matrix,
false-alarm rates, detection power, gains and times.  Importing this package imports no Dask.
"""

from .spec import CampaignSpecError, load_spec

__all__ = ["CampaignSpecError", "load_spec"]
