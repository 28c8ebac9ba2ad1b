"""A plan depends only on its request and arguments: no state is kept on the frozen PlanRequest between calls,
and the default method's inner run of the paper's Algorithm 1 behaves as the paper's method run alone."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from carmnav.planning import Hand, PlanningError, PlanRequest, plan_view


def _device_request(hand, near, far, reach):
    from carmnav.demo._room import demo_base_pose
    from carmnav.kinematics import load_device

    dev = load_device("arcadis-varic")
    return PlanRequest(roi_centre_mm=[0, 0, 967], beam_direction=[0, 0, 1], projector=dev.projector(np.eye(4)),
                       hands=() if hand is None else (hand,), device=dev, tracker_from_base=demo_base_pose(),
                       current_q=dev.home, reach=reach, near_mm=near, far_mm=far)


# Scenes where some candidates are unreachable by the fixed base (found by a seeded scan of random scenes).
# PAPER_OK: the paper's method finds a plan after rejecting a few unreachable candidates.
PAPER_OK = dict(hand=Hand([-14.89819001, 88.89728109, 815.3211045], radius_mm=2.0808520425763843),
                near=384.0292651364151, far=471.5991318601249, reach="fixed")
# BOTH_FAIL: no method reaches a pose; the error message counts the unreachable candidates tried.
BOTH_FAIL = dict(hand=Hand([-54.09550912, -93.74768528, 1036.26331696], radius_mm=7.804295938272201),
                 near=544.5664284600364, far=742.033935540274, reach="fixed")


def _outcome(request, method):
    """Everything a plan reports except its run time, or the error message."""
    try:
        p = plan_view(request, method=method)
    except PlanningError as e:
        return ("error", str(e))
    return ("plan", p.tracker_from_source.tolist(), p.mode, p.rejected, p.clearances_mm, p.cost,
            p.joints_fixed_base["joints"], p.joints_mobile_base["joints"])


@pytest.mark.parametrize("scene", [PAPER_OK, BOTH_FAIL], ids=["paper-ok", "both-fail"])
def test_paper_after_optimal_equals_paper_on_a_fresh_request(scene):
    shared = _device_request(**scene)
    _outcome(shared, "optimal")
    assert _outcome(shared, "paper") == _outcome(_device_request(**scene), "paper")


@pytest.mark.parametrize("method", ["paper", "optimal"])
@pytest.mark.parametrize("scene", [PAPER_OK, BOTH_FAIL], ids=["paper-ok", "both-fail"])
def test_planning_twice_gives_the_same_plan(scene, method):
    req = _device_request(**scene)
    first = _outcome(req, method)
    assert _outcome(req, method) == first
    assert _outcome(req, "paper" if method == "optimal" else "optimal") is not None
    assert _outcome(req, method) == first  # also after the other method


def test_the_request_is_not_written_to():
    req = _device_request(**PAPER_OK)
    before = dict(req.__dict__)
    for method in ("optimal", "paper"):
        _outcome(req, method)
    assert set(req.__dict__) == {f.name for f in dataclasses.fields(PlanRequest)}
    assert all(req.__dict__[k] is v for k, v in before.items())


def test_default_method_succeeds_where_the_paper_method_does_with_unreachable_candidates():
    """The paper's method plans PAPER_OK after rejecting unreachable candidates; the default method, which runs
    it as one of its candidates, must succeed too and not cost more."""
    paper = plan_view(_device_request(**PAPER_OK), method="paper")
    assert paper.rejected.get("unreachable", 0) > 0
    best = plan_view(_device_request(**PAPER_OK), method="optimal")
    assert best.cost["total"] <= paper.cost["total"] + 1e-9
    assert best.joints_fixed_base["reachable"] and best.joints_fixed_base["within_limits"]


def test_unreachable_message_suggests_a_change_that_is_not_already_made():
    with pytest.raises(PlanningError) as fixed:
        plan_view(_device_request(**BOTH_FAIL), method="paper")
    assert "reach=mobile" in str(fixed.value)
    mobile = dict(hand=None, near=800.0, far=900.0, reach="mobile")  # the C cannot reach 800 mm below
    with pytest.raises(PlanningError, match="cannot reach") as e:
        plan_view(_device_request(**mobile), method="paper")
    assert "reach=mobile" not in str(e.value)  # the base already moves: say what else to change
    assert "tracker_from_base" in str(e.value)
