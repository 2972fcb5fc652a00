"""Bench test campaigns: cases with pass criteria, run unattended, one verdict each, JUnit and
Markdown reports (``ieds campaign``; ROS-free: each run is an ``ieds launch`` process).

- :mod:`.spec`: the campaign file and its checks (:func:`load_campaign`);
- :mod:`.evaluate`: a case's criteria on its bag, the verdict;
- :mod:`.runner`: the runs (parallel lockstep runs on Dask, each on its own ROS domain),
  resume, progress (:func:`run_campaign`);
- :mod:`.report`, :mod:`.plots`: JUnit XML, ``report.md`` and the per-case plots.
"""
from ieds_tools.campaign.evaluate import ERROR, FAILED, INCONCLUSIVE, PASSED, CaseResult, Check
from ieds_tools.campaign.runner import CampaignResult, DomainPool, run_campaign
from ieds_tools.campaign.spec import Campaign, Case, load_campaign, packaged_campaigns

__all__ = ["ERROR", "FAILED", "INCONCLUSIVE", "PASSED", "Campaign", "CampaignResult", "Case",
           "CaseResult", "Check", "DomainPool", "load_campaign", "packaged_campaigns",
           "run_campaign"]
