"""Batch evaluation on dask.distributed: seeded cases mapped over a cluster, each result kept as it finishes.

- :func:`run_cases` runs ``case_fn(**params)`` for each case on a LocalCluster of processes (default) or a running
  scheduler (``scheduler="tcp://host:8786"``), with a progress bar; each case is written to
  ``<folder>/cases/<case_id>.json`` when it finishes, a case that raises is recorded as failed with its error, a
  rerun skips finished cases, and ``<folder>/results.jsonl`` merges them (one JSON line per case) at the end.
- :func:`connect` the client; a scheduler that does not answer is an :class:`~carmnav.errors.InputError`.
- :func:`phantom_registration_case` / :func:`phantom_registration_cases`: registration of the phantom's L3 from
  seeded offsets, as a case function; :func:`physics_registration_case` / :func:`physics_registration_cases` the
  same on X-rays of the physical model against a different planning CT (:func:`planning_ct`), the held-out
  evaluation of the verdict and the covariance.
- :func:`positioning_case` / :func:`positioning_cases`: one run of the paper's positioning experiment (setting 1
  manual, 2 IK with the base fixed, 3 IK with 8 DoF) in the simulated room of :mod:`carmnav.sim`.
dask and distributed are imported only when a batch runs (extra ``evaluation``). See docs/evaluation.md.
"""

from carmnav.evaluation._harness import (
    CASES_FOLDER,
    MERGED_FILE,
    BatchResult,
    CaseRecord,
    connect,
    read_results,
    run_cases,
)
from carmnav.evaluation._positioning import SETTINGS as POSITIONING_SETTINGS
from carmnav.evaluation._positioning import plan_for_cases, positioning_case, positioning_cases
from carmnav.evaluation._registration import (
    phantom_registration_case,
    phantom_registration_cases,
    physics_registration_case,
    physics_registration_cases,
    planning_ct,
)

__all__ = [
    "CASES_FOLDER",
    "MERGED_FILE",
    "POSITIONING_SETTINGS",
    "BatchResult",
    "CaseRecord",
    "connect",
    "phantom_registration_case",
    "phantom_registration_cases",
    "physics_registration_case",
    "physics_registration_cases",
    "plan_for_cases",
    "positioning_case",
    "positioning_cases",
    "planning_ct",
    "read_results",
    "run_cases",
]
