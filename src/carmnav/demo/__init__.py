"""The main job: ``carmnav demo`` runs every stage that exists on the built-in phantom and writes a report.

Stages live in ``_stage_<name>.py`` modules (``NAME``, ``run(ctx) -> StageResult``) listed in ``DEMO_STAGES``.
"""

from carmnav.demo._context import DemoContext, StageResult
from carmnav.demo._run import DEMO_STAGES, run_demo

__all__ = ["DEMO_STAGES", "DemoContext", "StageResult", "run_demo"]
