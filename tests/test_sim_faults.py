"""The declarative, seeded fault plan."""

import pytest

from btfrig.sim.faults import FaultPlan


def test_at_fires_on_the_nth_command_once():
    plan = FaultPlan([{"device": "rail", "kind": "alarm", "at": 3}])
    assert [plan.tick("rail") for _ in range(5)] == [set(), set(), {"alarm"}, set(), set()]
    assert plan.tick("lamp") == set()
    assert plan.history == [{"device": "rail", "id": None, "kind": "alarm", "command": 3}]


def test_at_with_count_and_id():
    plan = FaultPlan([{"device": "servos", "kind": "late_reply", "id": 2, "at": 2, "count": 2},
                      {"device": "servos", "kind": "overload", "at": 4}])
    seq = []
    for _ in range(3):
        for i in (1, 2):
            seq.append((i, plan.tick("servos", id=i)))
    # id 2's 2nd and 3rd commands are late; the bus's 4th command (any id) overloads
    assert seq == [(1, set()), (2, set()), (1, set()), (2, {"late_reply", "overload"}), (1, set()),
                   (2, {"late_reply"})]
    assert plan.commands("servos", id=2) == 3


def test_probability_is_seeded_and_per_device():
    rules = [{"device": "lamp", "kind": "error", "p": 0.3}, {"device": "rail", "kind": "error", "p": 0.3}]

    def run(seed, interleave):
        plan = FaultPlan(rules, seed=seed)
        out = []
        for k in range(200):
            if interleave and k % 3 == 0:
                plan.tick("rail")
            out.append(bool(plan.tick("lamp")))
        return out

    a, b, c = run(7, False), run(7, True), run(8, False)
    assert a == b  # other devices' traffic does not change a device's draws
    assert a != c
    assert 30 < sum(a) < 90


@pytest.mark.parametrize("rule, msg", [
    ({"device": "rail", "kind": "melt", "at": 1}, "unknown fault kind 'melt'"),
    ({"device": "rail", "kind": "alarm"}, "exactly one of 'at'"),
    ({"device": "rail", "kind": "alarm", "at": 1, "p": 0.5}, "exactly one of 'at'"),
    ({"device": "rail", "kind": "alarm", "at": 0}, r"at: must be an integer >= 1"),
    ({"device": "rail", "kind": "alarm", "p": 1.5}, r"p: must be in \[0, 1\]"),
    ({"device": "rail", "kind": "alarm", "at": 1, "when": 2}, "unknown field"),
    ({"kind": "alarm", "at": 1}, "'device' and 'kind' are required"),
])
def test_bad_rules_name_the_entry(rule, msg):
    with pytest.raises(ValueError, match=r"sim\.faults\[1\].*" + msg):
        FaultPlan([{"device": "lamp", "kind": "error", "at": 1}, rule])


def test_coerce():
    plan = FaultPlan()
    assert FaultPlan.coerce(plan) is plan
    assert FaultPlan.coerce(None).rules == []
