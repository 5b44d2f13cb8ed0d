"""Domain IDs the tools pick (nodes/env.py): the whole range, or the one a runner narrows it to."""
from __future__ import annotations

import random

import pytest

from pneumatic_control.nodes import env


def test_the_default_range_leaves_domain_0_to_the_user():
    assert env.domain_range({}) == env.DOMAIN_RANGE
    assert env.DOMAIN_RANGE[0] >= 1
    assert env.domain_range({env.RANGE_VARIABLE: " "}) == env.DOMAIN_RANGE


def test_a_narrowed_range_is_the_only_one_picked_from(monkeypatch):
    monkeypatch.setenv(env.RANGE_VARIABLE, "51-53")
    assert env.domain_range() == (51, 53)
    assert {env.pick_domain_id(random.Random(s)) for s in range(200)} == {51, 52, 53}
    assert env.isolated_env(base={})["ROS_DOMAIN_ID"] in {"51", "52", "53"}


@pytest.mark.parametrize("text, match", [
    ("51", "must be LO-HI"),
    ("a-b", "must be LO-HI"),
    ("1-2-3", "must be LO-HI"),
    ("0-10", "within 1-101"),
    ("90-200", "within 1-101"),
    ("60-50", "within 1-101"),
])
def test_a_bad_range_is_refused_with_the_variable_named(text, match):
    with pytest.raises(ValueError, match=match):
        env.domain_range({env.RANGE_VARIABLE: text})
